//! `anchordist anchors`: anchor distances and prior boxes from a dataset's labels.

use std::path::PathBuf;

use anchordist::anchors::objects::labelled_objects;
use anchordist::anchors::{compute_anchors, AnchorObject, DistanceFormat};
use anchordist::camera::DistanceTo;
use anchordist::data::dataset::Dataset;
use anchordist::files::write_atomic;
use anyhow::Context;

use super::dataset::DataArgs;

/// Arguments of `anchordist anchors`.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    data: DataArgs,
    /// Clusters (predictors per grid cell).
    #[arg(long, default_value_t = 5)]
    k: usize,
    /// The space distances are clustered in: normal, log or squared.
    #[arg(long, default_value = "squared", value_parser = parse_format)]
    format: DistanceFormat,
    /// Seed of the k-means++ seeding.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Image size boxes are measured against where a frame has no image (KITTI's label files
    /// come without images; its frames are about 1242x375).
    #[arg(long, default_value = "1242x375", value_parser = parse_size)]
    image_size: (u32, u32),
    /// The canonical camera the distances are clustered in (`kitti`, `none` or fy / height):
    /// each object's distance times this over its frame's fy / height. Give `config` the same.
    #[arg(long, default_value = "kitti", value_parser = super::values::reference_focal)]
    reference_focal: super::values::ReferenceFocal,
    /// Write the clusters as JSON here.
    #[arg(long, value_name = "anchors.json")]
    out: Option<PathBuf>,
    #[command(flatten)]
    bad_frames: super::values::BadFramesArg,
}

fn parse_format(s: &str) -> Result<DistanceFormat, String> {
    DistanceFormat::parse(s)
        .ok_or_else(|| format!("{s:?} is not a distance format (normal, log, squared)"))
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once('x')
        .ok_or_else(|| format!("{s:?} is not WIDTHxHEIGHT"))?;
    match (w.parse::<u32>(), h.parse::<u32>()) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => Ok((w, h)),
        _ => Err(format!("{s:?} is not WIDTHxHEIGHT with positive integers")),
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if let Some(out) = &args.out {
        args.data.check_output("--out", out)?;
    }
    let dataset = args.data.open()?;
    let (objects, frames, bad) = anchor_objects(
        &dataset,
        args.data.distance_to(),
        args.image_size,
        args.reference_focal.0,
        args.bad_frames.max_bad_frames,
    )?;
    let anchors = compute_anchors(&objects, args.k, args.format, args.seed)
        .with_context(|| format!("clustering the objects of {}", args.data.data.display()))?;
    outln!("{} frames ({} skipped as bad)", frames, bad);
    out!(
        "{}",
        anchors.table(args.image_size.0 as f64, args.image_size.1 as f64)
    );
    if let Some(out) = &args.out {
        let json = serde_json::to_string_pretty(&anchors)?;
        write_atomic(out, (json + "\n").as_bytes())
            .with_context(|| format!("writing {}", out.display()))?;
        outln!("wrote {}", out.display());
    }
    Ok(())
}

/// Every target object of a dataset as the clustering sees it
/// ([`anchordist::anchors::objects::labelled_objects`]), with the number of frames read and
/// skipped, warning of the skipped ones; more than `max_bad_frames` of them skipped (or all)
/// fails, naming the first.
pub fn anchor_objects(
    dataset: &Dataset,
    distance_to: DistanceTo,
    fallback_size: (u32, u32),
    reference_focal: Option<f64>,
    max_bad_frames: f64,
) -> anyhow::Result<(Vec<AnchorObject>, usize, usize)> {
    let (frames, mut bad) = dataset.all_labels()?;
    let objects = labelled_objects(
        dataset,
        &frames,
        distance_to,
        fallback_size,
        reference_focal,
        &mut bad,
    )?;
    for w in bad.warnings(10) {
        eprintln!("{w}");
    }
    let total = dataset.frames().len();
    bad.check(total, max_bad_frames)?;
    Ok((objects, total - bad.len(), bad.len()))
}
