//! `anchordist dataset`: statistics and contact sheets of a dataset in KITTI layout.

use std::path::{Path, PathBuf};

use anchordist::data::dataset::BadFrames;
use anchordist::data::stats::LabelStats;
use anchordist::picture::sheet::{contact_sheet, SheetOptions};
use anyhow::bail;

pub use super::data_args::DataArgs;

/// Arguments of `anchordist dataset`: one of its subcommands.
pub type Args = super::Subcommands<What>;

#[derive(clap::Subcommand)]
pub enum What {
    /// Object counts per class, distance and depth histograms, box sizes.
    Stats {
        #[command(flatten)]
        data: DataArgs,
        /// Also draw the class counts and the distance, depth and box-height histograms into
        /// this PNG.
        #[arg(long, value_name = "FILE.png")]
        png: Option<PathBuf>,
    },
    /// Whether every frame of the split has its image, labels and calibration, and each
    /// reads: lists what is missing or malformed and exits non-zero if anything is.
    Check {
        #[command(flatten)]
        data: DataArgs,
        /// Decode every image too (else only its header is read): slower, and finds
        /// truncated files.
        #[arg(long)]
        decode: bool,
        /// Messages shown per kind of problem.
        #[arg(long, default_value_t = 10)]
        show: usize,
    },
    /// A contact sheet of frames with their labels drawn.
    Show {
        #[command(flatten)]
        data: DataArgs,
        /// How many frames (the first ones of the split that load).
        #[arg(long, default_value_t = 12)]
        frames: usize,
        /// The PNG to write.
        #[arg(long, value_name = "FILE.png")]
        out: PathBuf,
        /// Frames per row.
        #[arg(long, default_value_t = 2)]
        columns: usize,
        /// Width of each frame on the sheet, pixels.
        #[arg(long, default_value_t = 800)]
        tile_width: u32,
    },
}

/// The most frames one sheet may hold, so that the image stays of a size a viewer opens.
const MAX_SHEET_FRAMES: usize = 256;

fn print_bad(bad: &BadFrames) {
    for w in bad.warnings(10) {
        eprintln!("{w}");
    }
}

/// Runs `anchordist dataset stats`, `check` or `show`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        What::Stats { data, png } => {
            if let Some(png) = &png {
                data.check_output("--png", png)?;
            }
            stats(&data, png.as_deref())
        }
        What::Check { data, decode, show } => check(&data, decode, show),
        What::Show {
            data,
            frames,
            out,
            columns,
            tile_width,
        } => {
            data.check_output("--out", &out)?;
            show(&data, frames, &out, columns, tile_width)
        }
    }
}

fn check(args: &DataArgs, decode: bool, show: usize) -> anyhow::Result<()> {
    let dataset = args.open()?;
    let bar = indicatif::ProgressBar::new(dataset.frames().len() as u64).with_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames checked, eta {eta}")?,
    );
    let report =
        anchordist::data::check::check(&dataset, decode, |done| bar.set_position(done as u64));
    bar.finish_and_clear();
    outln!("dataset {}:", args.data.display());
    for line in report.lines(show) {
        outln!("{line}");
    }
    if !report.is_whole() {
        bail!(
            "{} of {} frames of {} have missing or malformed files",
            report.bad_frames(),
            report.frames,
            args.data.display()
        );
    }
    Ok(())
}

fn stats(args: &DataArgs, png: Option<&Path>) -> anyhow::Result<()> {
    let dataset = args.open()?;
    let (frames, bad) = dataset.all_labels()?;
    print_bad(&bad);
    let to = args.distance_to();
    let s = LabelStats::new(frames.iter().map(|(_, l)| l), to);
    outln!(
        "dataset {}: {} frames listed, {} read, {} skipped",
        args.data.display(),
        dataset.frames().len(),
        s.frames,
        bad.len()
    );
    let names: Vec<&str> = args.classes.iter().map(|c| c.name()).collect();
    let selected = names.join(",");
    out!("{}", s.summary(&selected, to));
    if let Some(path) = png {
        super::save_png(&s.figure(&selected, to), path)?;
        outln!("wrote {}", path.display());
    }
    Ok(())
}

fn show(
    args: &DataArgs,
    n: usize,
    out: &Path,
    columns: usize,
    tile_width: u32,
) -> anyhow::Result<()> {
    if n == 0 || n > MAX_SHEET_FRAMES {
        bail!("--frames must be 1..={MAX_SHEET_FRAMES}, got {n}");
    }
    if !(1..=16).contains(&columns) {
        bail!("--columns must be 1..=16, got {columns}");
    }
    if !(64..=4096).contains(&tile_width) {
        bail!("--tile-width must be 64..=4096, got {tile_width}");
    }
    let dataset = args.open()?;
    let (frames, bad) = dataset.first_frames(n)?;
    print_bad(&bad);
    if frames.is_empty() {
        bail!("no frame of {} could be loaded", args.data.display());
    }
    let opts = SheetOptions {
        columns,
        tile_width,
        distance_to: args.distance_to(),
        ..SheetOptions::default()
    };
    let sheet = contact_sheet(&frames, &opts);
    super::save_png(&sheet, out)?;
    outln!(
        "wrote {} ({} frames, {}x{}; {} skipped)",
        out.display(),
        frames.len(),
        sheet.width(),
        sheet.height(),
        bad.len()
    );
    Ok(())
}
