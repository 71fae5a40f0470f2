//! `anchordist config`: writes the `.cfg` of a detector from anchors computed by
//! `anchordist anchors`.

use std::path::PathBuf;

use anchordist::anchors::Anchors;
use anchordist::boxes::ObjectClass;
use anchordist::camera::DistanceTo;
use anchordist::config::detector_cfg;
use anchordist::data::dataset::{Dataset, DatasetConfig};
use anchordist::files::write_atomic;
use anchordist::head::method::Method;
use anchordist::network::DetectorShape;
use anyhow::Context;

/// Arguments of `anchordist config`.
#[derive(clap::Args)]
pub struct Args {
    /// Anchors from `anchordist anchors --out`.
    #[arg(long, value_name = "anchors.json")]
    anchors: PathBuf,
    /// Width multiplier of every layer (1, 0.5, 0.25, 0.125).
    #[arg(long, default_value_t = 1.0, value_parser = super::values::width_multiplier)]
    mult: f32,
    /// Input width, a multiple of 32.
    #[arg(long, default_value_t = 1280, value_parser = super::values::input_side)]
    width: usize,
    /// Input height, a multiple of 32.
    #[arg(long, default_value_t = 384, value_parser = super::values::input_side)]
    height: usize,
    /// YOLOv2's passthrough layer.
    #[arg(long)]
    passthrough: bool,
    /// The variant of docs/method.md §6: anchor-distance (the method), box-no-prior (2D anchors
    /// without a distance prior), box-mean (2D anchors with their cluster's mean distance) or
    /// 3d-proj (2D anchors predicting each object's dimensions and orientation, the distance
    /// fitted from them; needs --data for the classes' mean dimensions).
    #[arg(long, alias = "method", default_value = "anchor-distance")]
    variant: Method,
    /// For 3d-proj: the dataset root in KITTI layout whose labels give each class's mean
    /// dimensions, stored in the configuration.
    #[arg(long)]
    data: Option<PathBuf>,
    /// For 3d-proj: the frames of --data to take the mean dimensions from (default: all).
    #[arg(long, requires = "data")]
    split: Option<PathBuf>,
    /// Class names, comma-separated (one name: a single class).
    #[arg(long, default_value = "Car")]
    classes: String,
    /// Measure distances to the 3D centre instead of the bottom centre.
    #[arg(long)]
    centre: bool,
    /// The canonical camera of the model's distances: `kitti`, `none` (metric distances,
    /// as models made before it), or a focal length per image height (fy / height).
    /// Detection scales distances by the ratio of this to the camera given.
    #[arg(long, default_value = "kitti", value_parser = super::values::reference_focal)]
    reference_focal: super::values::ReferenceFocal,
    /// Leave out the distance log-variances (`distance_uncertainty=0`), as the published
    /// configuration does: detections then have no distance sigma. Always so for 3d-proj,
    /// whose fitted distance has none.
    #[arg(long)]
    no_distance_uncertainty: bool,
    /// Where to write the cfg (default: stdout).
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if let Some(out) = &args.out {
        let data: Vec<_> = args.data.iter().map(|d| ("--data", d.as_path())).collect();
        anchordist::paths::check_output(("--out", out), &[("--anchors", &args.anchors)], &data)?;
    }
    let text = std::fs::read_to_string(&args.anchors)
        .with_context(|| format!("reading {}", args.anchors.display()))?;
    let anchors: Anchors = serde_json::from_str(&text)
        .with_context(|| format!("{}: not an anchors file", args.anchors.display()))?;
    let classes: Vec<String> = args
        .classes
        .split(',')
        .map(|c| c.trim().to_string())
        .collect();
    let box_3d = match (&args.data, args.variant) {
        (Some(data), Method::Projection3d) => {
            let targets = classes
                .iter()
                .map(|c| {
                    ObjectClass::parse(c)
                        .with_context(|| format!("--classes: {c:?} is not a KITTI class"))
                })
                .collect::<anyhow::Result<_>>()?;
            let dataset = Dataset::open(
                data,
                args.split.as_deref(),
                DatasetConfig {
                    classes: targets,
                    ..DatasetConfig::default()
                },
            )?;
            Some(
                super::mean_dimensions(&dataset, &classes)
                    .with_context(|| format!("the mean dimensions of --data {}", data.display()))?,
            )
        }
        (None, Method::Projection3d) => {
            anyhow::bail!("--method 3d-proj needs --data: its classes' mean dimensions")
        }
        (Some(_), _) => anyhow::bail!("--data is for --method 3d-proj only"),
        (None, _) => None,
    };
    let distance_to = if args.centre {
        DistanceTo::Centre
    } else {
        DistanceTo::BottomCentre
    };
    let mut head = args
        .variant
        .head(&anchors, classes, distance_to, box_3d)
        .with_context(|| format!("{}", args.anchors.display()))?;
    head.reference_focal = args.reference_focal.0;
    head.distance_uncertainty = !args.no_distance_uncertainty && head.box_3d.is_none();
    let shape = DetectorShape {
        width_multiplier: args.mult,
        predictors: head.predictors(),
        classes: head.score_channels(),
        passthrough: args.passthrough,
        distance_uncertainty: head.distance_uncertainty,
        box_3d: head.box_3d.is_some(),
    };
    let cfg = detector_cfg(&shape, args.width, args.height, &head)?;
    match &args.out {
        Some(out) => write_atomic(out, cfg.as_bytes())
            .with_context(|| format!("writing {}", out.display()))?,
        None => out!("{cfg}"),
    }
    Ok(())
}
