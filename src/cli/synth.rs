//! `anchordist synth`: writes a synthetic KITTI-layout dataset.

use std::path::PathBuf;

use anchordist::data::sensor::SensorEffects;
use anchordist::data::synth::camera::MountRange;
use anchordist::data::synth::{write_dataset, DatasetSpec, SceneDetail};
use anchordist::paths::{check_output, check_replace};
use anchordist::Threads;
use anyhow::Context as _;

/// Arguments of `anchordist synth`.
#[derive(clap::Args)]
pub struct Args {
    /// Root of the dataset to write (`training/`, `ImageSets/` are created under it).
    #[arg(long)]
    out: PathBuf,
    /// Number of frames.
    #[arg(long, value_parser = super::values::synth_frames)]
    frames: usize,
    /// Seed; the same seed and size give the same dataset, whatever the thread count.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Frame width in pixels.
    #[arg(long, default_value_t = 1242)]
    width: u32,
    /// Frame height in pixels.
    #[arg(long, default_value_t = 375)]
    height: u32,
    /// Focal lengths relative to KITTI's camera at this size, about the same principal point
    /// (2: a lens of twice the focal length, half the field of view), written into each
    /// frame's calib file; 0.25 to 4.
    #[arg(long, default_value_t = 1.0, value_parser = super::values::finite_positive_f64)]
    focal_scale: f64,
    /// The camera's height over the road, metres, drawn per frame from `MIN..MAX` (or one
    /// value); 0.3 to 4. Written into each calib file as `camera_height` when not KITTI's.
    #[arg(long, default_value = "1.65", value_name = "METRES", value_parser = super::values::range)]
    camera_height: [f64; 2],
    /// The camera's pitch beyond each frame's jitter of a few tenths of a degree, degrees
    /// (positive: looking down), drawn per frame from `MIN..MAX` (or one value); within +-10.
    /// Written into each calib file (with the jitter, radians) as `camera_pitch` when not 0.
    #[arg(long, default_value = "0", value_name = "DEGREES", allow_hyphen_values = true, value_parser = super::values::range)]
    pitch: [f64; 2],
    /// Share of frames listed in `ImageSets/val.txt` (KITTI's usual split: about 0.5).
    #[arg(long, default_value_t = 0.5, value_parser = super::values::fraction_0_1)]
    val_fraction: f64,
    /// Camera effects drawn per frame onto the render: `all`, `none`, or a comma-separated
    /// list of vignetting, chromatic, blur, motion-blur, exposure, white-balance, noise,
    /// tone-curve, jpeg.
    #[arg(long, default_value = "none", value_name = "EFFECTS")]
    sensor: SensorEffects,
    /// Richer scene details drawn per frame: `all`, `none`, or a comma-separated list of
    /// shadows (sun and contact shadows on the ground), textures (noise on walls, foliage,
    /// bark, poles), boundaries (hedges, fences and low walls along the pavements).
    #[arg(long, default_value = "none", value_name = "DETAILS")]
    detail: SceneDetail,
    /// Write into --out even if it is not empty (an existing dataset's frames are replaced).
    #[arg(long)]
    force: bool,
}

/// Generates the dataset with a progress bar, then prints what was written.
pub fn run(args: Args, threads: &Threads) -> anyhow::Result<()> {
    check_output(("--out", &args.out), &[], &[])?;
    check_replace(&args.out, "a non-empty folder", args.force)?;
    let spec = DatasetSpec {
        frames: args.frames,
        seed: args.seed,
        width: args.width,
        height: args.height,
        focal_scale: args.focal_scale,
        mount: MountRange {
            height: args.camera_height,
            pitch: args.pitch.map(f64::to_radians),
        },
        val_fraction: args.val_fraction,
        sensor: args.sensor,
        detail: args.detail,
    };
    let bar = indicatif::ProgressBar::new(args.frames as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} frames, {per_sec}, eta {eta}",
        )
        .context("progress bar template")?,
    );
    let start = std::time::Instant::now();
    let summary = write_dataset(&args.out, &spec, threads, &|| bar.inc(1))
        .with_context(|| format!("writing a synthetic dataset to {}", args.out.display()))?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    outln!(
        "{}: {} frames of {}x{} ({} train, {} val), {} Car and {} DontCare labels, \
         {:.1} frames/s on {} threads",
        args.out.display(),
        summary.frames,
        args.width,
        args.height,
        summary.train,
        summary.val,
        summary.cars,
        summary.dont_care,
        summary.frames as f64 / secs.max(1e-9),
        threads.count()
    );
    Ok(())
}
