//! `anchordist adapt`: a model's batch-norm statistics measured on unlabelled frames of a new
//! domain (real photographs, another camera), written as a new model.

use std::path::PathBuf;

use anchordist::data::augment::InputSize;
use anchordist::data::dataset::{read_image, BadFrames, Dataset, DatasetConfig};
use anchordist::data::resize::resize_into;
use anchordist::model::Model;
use anchordist::tensor::Tensor;
use anchordist::train::adapt::BatchNormAdapter;
use anchordist::Threads;
use anyhow::{bail, Context as _};

use super::data_args::ModelFrames;

/// Arguments of `anchordist adapt`.
#[derive(clap::Args)]
#[command(
    mut_args(super::help_of("weights", "The model to adapt (`.adw`)")),
    mut_args(super::help_of(
        "data",
        "Frames of the new domain: a folder in KITTI layout (its `image_2`; labels are not \
         read, and need not exist)"
    )),
    mut_args(super::help_of(
        "split",
        "A split file of the frame ids to measure (default: every image); a relative path \
         not found from here is looked for under --data"
    ))
)]
pub struct Args {
    #[command(flatten)]
    inputs: ModelFrames,
    /// At most this many frames, the first of the split.
    #[arg(long, default_value_t = 500)]
    frames: usize,
    /// The adapted model to write (never the input).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    bad_frames: super::values::BadFramesArg,
}

/// Measures, adapts and writes the model, printing how far each layer's statistics moved.
pub fn run(args: Args, threads: &Threads) -> anyhow::Result<()> {
    let split = args.inputs.split_file(None);
    args.inputs.check_output(&args.out, split.as_deref(), &[])?;
    let mut model = Model::load(&args.inputs.weights)?;
    let size = InputSize::new(model.config.width as u32, model.config.height as u32)?;
    let dataset = Dataset::open(
        &args.inputs.data,
        split.as_deref(),
        DatasetConfig::default(),
    )?;
    let ids: Vec<&String> = dataset.frames().iter().take(args.frames).collect();
    if ids.is_empty() {
        bail!("{} lists no frames to measure", args.inputs.data.display());
    }
    let bar = indicatif::ProgressBar::new(ids.len() as u64).with_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames measured, eta {eta}")?,
    );
    let mut adapter = BatchNormAdapter::new();
    let (w, h) = (size.width() as usize, size.height() as usize);
    let mut input = Tensor::from_vec([1, 3, h, w], vec![0.0; 3 * w * h])?;
    let total = ids.len();
    let mut bad = BadFrames::default();
    for id in ids {
        let path = dataset.image_path(id);
        let image = match read_image(&path, &dataset.config().limits) {
            Ok(image) => image,
            Err(e) => {
                bad.record(id, e.to_string());
                bar.inc(1);
                continue;
            }
        };
        resize_into(&image, size, input.data_mut());
        adapter
            .observe(&mut model.network, threads, &input)
            .with_context(|| format!("measuring {}", path.display()))?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    for w in bad.warnings(5) {
        eprintln!("{w}");
    }
    bad.check(total, args.bad_frames.max_bad_frames)?;
    let report = adapter.finish(&mut model.network);
    model.save(&args.out)?;
    let shifts: Vec<String> = report
        .mean_shift
        .iter()
        .map(|s| format!("{s:.2}"))
        .collect();
    outln!(
        "adapted {} batch-norm layers of {} on {} frames of {}; mean shift per layer, in old standard deviations: {}",
        report.layers,
        args.inputs.weights.display(),
        report.images,
        args.inputs.data.display(),
        shifts.join(" ")
    );
    outln!("wrote {}", args.out.display());
    Ok(())
}
