//! `anchordist detect`: runs a detector on images and writes what it found.

use std::path::PathBuf;

use anchordist::camera::Intrinsics;
use anchordist::data::dataset::{list_images, read_image, BadFrames, ImageLimits};
use anchordist::data::kitti::read_calib;
use anchordist::data::resize::PixelView;
use anchordist::data::synth::camera::calib as kitti_calib;
use anchordist::detector::results::write_kitti_results;
use anchordist::detector::Detector;
use anchordist::schemas::detections_json;

use anchordist::paths::check_output;
use anchordist::picture::visualize::write_views;
use anyhow::bail;

/// Arguments of `anchordist detect`.
#[derive(clap::Args)]
pub struct Args {
    /// The model.
    #[arg(long)]
    weights: PathBuf,
    /// One image.
    #[arg(long, conflicts_with = "dir")]
    image: Option<PathBuf>,
    /// Every image (PNG or JPEG) in a folder; other files are reported and skipped.
    #[arg(long)]
    dir: Option<PathBuf>,
    /// A KITTI calib file for the camera (default: KITTI's usual P2, scaled to the image).
    #[arg(long, conflicts_with = "camera")]
    calib: Option<PathBuf>,
    /// The camera's intrinsics in the images' pixels, `fx,fy,cx,cy` (instead of a KITTI calib
    /// file).
    #[arg(long, value_name = "FX,FY,CX,CY", value_parser = super::values::intrinsics)]
    camera: Option<Intrinsics>,
    /// Write annotated and bird's-eye PNGs here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON line per image (`anchordist.detections/2`, docs/schemas.md).
    #[arg(long)]
    json: bool,
    /// Write KITTI result files (16 fields; class-mean dimensions, no yaw) here; with a model
    /// that predicts distance sigmas, also `distance_sigma/{id}.txt` under it: per detection,
    /// in the result file's order, its distance and sigma in metres (a subfolder, so that
    /// KITTI's tools, which read every `.txt` of the folder, see only results).
    #[arg(long)]
    kitti_results: Option<PathBuf>,
    /// Detections below this score are dropped, in [0, 1].
    #[arg(long, default_value_t = 0.5, value_parser = super::values::fraction_0_1)]
    score_threshold: f64,
    /// Same-class boxes overlapping more than this are suppressed, in [0, 1].
    #[arg(long, default_value_t = 0.45, value_parser = super::values::fraction_0_1)]
    nms_iou: f64,
    /// Write each image's network input and raw output, before decoding (F32 tensors `input`
    /// and `pred` of `export onnx`'s graph), as `DIR/NAME.safetensors`.
    #[arg(long, value_name = "DIR")]
    raw_out: Option<PathBuf>,
    #[command(flatten)]
    bad_frames: super::values::BadFramesArg,
    /// Store the streamed Winograd weights of the layers over at least this many input
    /// channels in half precision (512 when no number is given), as `bench infer
    /// --half-weights`.
    #[arg(long, value_name = "MIN_CHANNELS", num_args = 0..=1, default_missing_value = "512")]
    half_weights: Option<usize>,
}

/// What `detect` says once when no `--calib` is given: distances and positions are only right
/// for the camera the model assumes.
fn default_camera_warning(camera: &Intrinsics, width: u32, height: u32) -> String {
    format!(
        "warning: no --calib given: assuming KITTI's camera scaled to each image \
         (for {width}x{height}: fx {:.1}, fy {:.1}, cx {:.1}, cy {:.1}); distances are only \
         right for that camera: give yours with --camera FX,FY,CX,CY or --calib FILE (a KITTI \
         calib file)",
        camera.fx, camera.fy, camera.cx, camera.cy
    )
}

pub fn run(args: Args, threads: &anchordist::Threads) -> anyhow::Result<()> {
    let mut inputs = vec![("--weights", args.weights.as_path())];
    inputs.extend(args.image.as_deref().map(|p| ("--image", p)));
    inputs.extend(args.dir.as_deref().map(|p| ("--dir", p)));
    inputs.extend(args.calib.as_deref().map(|p| ("--calib", p)));
    for (flag, out) in [
        ("--out", &args.out),
        ("--kitti-results", &args.kitti_results),
        ("--raw-out", &args.raw_out),
    ] {
        if let Some(out) = out {
            check_output((flag, out), &inputs, &[])?;
        }
    }
    let mut detector = Detector::from_file(&args.weights, threads.count())?;
    detector.score_threshold = args.score_threshold;
    detector.nms_iou = args.nms_iou;
    detector.use_half_weights(args.half_weights)?;
    let images: Vec<PathBuf> = match (&args.image, &args.dir) {
        (Some(i), _) => vec![i.clone()],
        (None, Some(d)) => {
            let (images, skipped) = list_images(d)?;
            for path in &skipped {
                eprintln!(
                    "warning: skipped {}: not a PNG or JPEG image",
                    path.display()
                );
            }
            images
        }
        (None, None) => bail!("give --image FILE or --dir DIR"),
    };
    let given = match (&args.calib, args.camera) {
        (Some(c), _) => Some(Intrinsics::from_projection(read_calib(c)?.p2())),
        (None, camera) => camera,
    };
    for dir in [&args.out, &args.kitti_results, &args.raw_out]
        .into_iter()
        .flatten()
    {
        anchordist::files::create_dir(dir)?;
    }
    let mut warned_default_camera = false;
    let mut bad = BadFrames::default();
    for path in &images {
        let image = match read_image(path, &ImageLimits::default()) {
            Ok(image) => image,
            Err(e) => {
                eprintln!("warning: skipped image {}: {e}", path.display());
                bad.record(&path.display().to_string(), e.to_string());
                continue;
            }
        };
        let (w, h) = image.dimensions();
        let camera = match given {
            Some(camera) => camera,
            None => {
                let camera = Intrinsics::from_projection(kitti_calib(w, h).p2());
                if !warned_default_camera {
                    warned_default_camera = true;
                    eprintln!("{}", default_camera_warning(&camera, w, h));
                }
                camera
            }
        };
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_default();
        if let Some(dir) = &args.raw_out {
            let file = dir.join(format!("{stem}.safetensors"));
            detector
                .forward_raw(&PixelView::rgb(&image))?
                .save_safetensors(&file)?;
        }
        let detections = detector.detect(&image, &camera)?.to_vec();
        let names: Vec<&str> = detections
            .iter()
            .map(|d| detector.class_name(d.class))
            .collect();
        if args.json {
            outln!(
                "{}",
                detections_json(&path.display().to_string(), &detections, |c| detector
                    .class_name(c))
            );
        } else {
            outln!("{}: {} detections", path.display(), detections.len());
            for (d, name) in detections.iter().zip(&names) {
                let sigma = d
                    .distance_sigma
                    .map(|s| format!(" \u{b1} {s:.1}"))
                    .unwrap_or_default();
                outln!(
                    "  {} {:.2} box [{:.0}, {:.0}, {:.0}, {:.0}] distance {:.1}{sigma} m at x {:.2} y {:.2} z {:.2}",
                    name, d.score, d.bbox[0], d.bbox[1], d.bbox[2], d.bbox[3], d.distance, d.position[0], d.position[1], d.position[2]
                );
            }
        }
        if let Some(out) = &args.out {
            write_views(out, &stem, &image, &detections, None)?;
        }
        if let Some(dir) = &args.kitti_results {
            let sigmas = detector.predicts_distance_sigma();
            write_kitti_results(dir, &stem, &detections, &names, sigmas)?;
        }
    }
    if !bad.is_empty() {
        eprintln!(
            "warning: {} of {} images were bad and skipped",
            bad.len(),
            images.len()
        );
    }
    // After every readable image: one bad image does not stop the others.
    bad.check(images.len(), args.bad_frames.max_bad_frames)?;
    Ok(())
}
