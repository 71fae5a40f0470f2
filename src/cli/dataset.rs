//! `anchordist dataset`: statistics and contact sheets of a dataset in KITTI layout.

use std::path::{Path, PathBuf};

use anchordist::data::dataset::{BadFrames, Dataset, DatasetConfig, ImageLimits};
use anchordist::data::geometry::DistanceTo;
use anchordist::data::kitti::ObjectClass;
use anchordist::data::sheet::{contact_sheet, SheetOptions};
use anchordist::data::stats::{mean_and_sd, percentile, Histogram, LabelStats};
use anchordist::plot::{self, Chart};
use anyhow::bail;

/// Arguments of `anchordist dataset`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand)]
enum What {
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

/// Where a dataset is and how to read it (shared by every command that reads one).
#[derive(clap::Args)]
pub struct DataArgs {
    /// Dataset root in KITTI layout (ROOT/training/{image_2,label_2,calib} or ROOT/{...}).
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// A split file, one frame id per line; a relative path not found from here is looked for
    /// under --data (so `--split ImageSets/val.txt` works). Default: every label file.
    #[arg(long, value_name = "FILE")]
    split: Option<PathBuf>,
    /// Fail on the first bad frame instead of skipping it with a warning.
    #[arg(long)]
    strict: bool,
    /// Target classes, comma-separated (Car, Van, Truck, Pedestrian, Cyclist, ...); `--class`
    /// is the same option.
    #[arg(long, alias = "class", value_delimiter = ',', default_value = "Car", value_parser = parse_class)]
    classes: Vec<ObjectClass>,
    /// Measure distances to the bottom centre (KITTI location, the published definition) or
    /// to the 3D box centre.
    #[arg(long, value_enum, default_value_t = DistanceArg::Bottom)]
    distance_to: DistanceArg,
    /// Refuse images wider than this before decoding them.
    #[arg(long, default_value_t = ImageLimits::default().max_width)]
    max_width: u32,
    /// Refuse images taller than this before decoding them.
    #[arg(long, default_value_t = ImageLimits::default().max_height)]
    max_height: u32,
    /// Refuse image files larger than this many bytes.
    #[arg(long, default_value_t = ImageLimits::default().max_bytes)]
    max_bytes: u64,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum DistanceArg {
    Bottom,
    Centre,
}

fn parse_class(s: &str) -> Result<ObjectClass, String> {
    match ObjectClass::parse(s.trim()) {
        Some(ObjectClass::DontCare) => Err("DontCare marks ignore regions; it is not a target class".into()),
        Some(c) => Ok(c),
        None => Err(format!(
            "{s:?} is not a KITTI class (Car, Van, Truck, Pedestrian, Person_sitting, Cyclist, Tram, Misc)"
        )),
    }
}

impl DataArgs {
    pub fn distance_to(&self) -> DistanceTo {
        match self.distance_to {
            DistanceArg::Bottom => DistanceTo::BottomCentre,
            DistanceArg::Centre => DistanceTo::Centre,
        }
    }

    pub fn open(&self) -> anyhow::Result<Dataset> {
        let config = DatasetConfig {
            classes: self.classes.clone(),
            strict: self.strict,
            limits: ImageLimits {
                max_width: self.max_width,
                max_height: self.max_height,
                max_bytes: self.max_bytes,
            },
            ..DatasetConfig::default()
        };
        let split = self.split.as_ref().map(|split| {
            let under_data = self.data.join(split);
            if split.is_relative() && !split.exists() && under_data.exists() {
                under_data
            } else {
                split.clone()
            }
        });
        Ok(Dataset::open(&self.data, split.as_deref(), config)?)
    }

    /// Refuses `output` (named by `flag`) over the dataset or the split file.
    pub fn check_output(&self, flag: &str, output: &Path) -> anyhow::Result<()> {
        let split: Vec<_> = self
            .split
            .as_deref()
            .map(|p| ("--split", p))
            .into_iter()
            .collect();
        anchordist::paths::check_output((flag, output), &split, &[("--data", &self.data)])?;
        Ok(())
    }
}

fn print_bad(bad: &BadFrames) {
    for w in bad.warnings(10) {
        eprintln!("{w}");
    }
}

/// Runs `anchordist dataset stats`, `check` or `show`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.what {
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
    outln!("objects per class (all label lines):");
    for c in ObjectClass::ALL {
        outln!("  {:<15} {:>7}", c.name(), s.count(c));
    }
    outln!(
        "  {:<15} {:>7}",
        "total",
        s.class_counts.values().sum::<usize>()
    );
    let names: Vec<&str> = args.classes.iter().map(|c| c.name()).collect();
    let selected = names.join(",");
    outln!("selected classes {selected}: {} objects", s.distances.len());
    let what = match to {
        DistanceTo::BottomCentre => "to the bottom centre",
        DistanceTo::Centre => "to the 3D centre",
    };
    let pct = |v: &[f64]| {
        [
            0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0,
        ]
        .map(|p| percentile(v, p).map_or("-".to_string(), |x| format!("{x:.1}")))
        .join(" ")
    };
    outln!(
        "distance (m, {what}) min, deciles, max: {}",
        pct(&s.distances)
    );
    let dist = Histogram::uniform(&s.distances, 0.0, 100.0, 5.0);
    out!("{}", dist.to_text("m", 40));
    outln!("depth z (m) min, deciles, max: {}", pct(&s.depths));
    let depth = Histogram::uniform(&s.depths, 0.0, 100.0, 5.0);
    out!("{}", depth.to_text("m", 40));
    for (name, v) in [("width", &s.box_widths), ("height", &s.box_heights)] {
        let p = [5.0, 25.0, 50.0, 75.0, 95.0]
            .map(|q| percentile(v, q).map_or("-".to_string(), |x| format!("{x:.1}")));
        outln!(
            "box {name} (px) p5 {} p25 {} p50 {} p75 {} p95 {}",
            p[0],
            p[1],
            p[2],
            p[3],
            p[4]
        );
    }
    let dims = &s.dimensions;
    for (name, values) in [
        (
            "height",
            dims.iter().map(|d| d.height).collect::<Vec<f32>>(),
        ),
        ("width", dims.iter().map(|d| d.width).collect()),
        ("length", dims.iter().map(|d| d.length).collect()),
    ] {
        match mean_and_sd(values.into_iter().map(f64::from)) {
            Some((mean, sd)) => outln!("3D {name} (m) mean {mean:.3} sd {sd:.3}"),
            None => outln!("3D {name} (m) -"),
        }
    }
    if let Some(path) = png {
        let counts: Vec<f64> = ObjectClass::ALL
            .iter()
            .map(|&c| s.count(c) as f64)
            .collect();
        let class_names: Vec<&str> = ObjectClass::ALL.iter().map(|c| c.name()).collect();
        let heights = Histogram::uniform(&s.box_heights, 0.0, 400.0, 20.0);
        let f = |h: &Histogram| h.counts.iter().map(|&c| c as f64).collect::<Vec<f64>>();
        let panels = [
            plot::bars(
                &Chart::new("objects per class", "objects", ""),
                &class_names,
                &counts,
            ),
            plot::histogram(
                &Chart::new(
                    &format!("{selected} distance ({what})"),
                    "distance (m)",
                    "objects",
                ),
                &dist.edges,
                &f(&dist),
            ),
            plot::histogram(
                &Chart::new(&format!("{selected} depth z"), "depth (m)", "objects"),
                &depth.edges,
                &f(&depth),
            ),
            plot::histogram(
                &Chart::new(
                    &format!("{selected} 2D box height"),
                    "height (px)",
                    "objects",
                ),
                &heights.edges,
                &f(&heights),
            ),
        ];
        let (w, h) = panels[0].dimensions();
        let mut img = image::RgbImage::from_pixel(2 * w, 2 * h, image::Rgb([255, 255, 255]));
        for (i, p) in panels.iter().enumerate() {
            anchordist::draw::paste(
                &mut img,
                p,
                (i % 2) as i64 * w as i64,
                (i / 2) as i64 * h as i64,
            );
        }
        super::save_png(&img, path)?;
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
    let mut bad = BadFrames::default();
    let mut frames = Vec::with_capacity(n);
    for id in dataset.frames() {
        if frames.len() == n {
            break;
        }
        if let Some(f) = dataset.policy(id, dataset.load(id), &mut bad)? {
            frames.push(f);
        }
    }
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
