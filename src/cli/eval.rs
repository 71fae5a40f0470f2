//! `anchordist eval`: a detector's depth and detection metrics on a dataset (METHOD.md §7).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anchordist::data::augment::{AugmentConfig, InputSize};
use anchordist::data::dataset::{Dataset, DatasetConfig};
use anchordist::data::loader::{Loader, LoaderConfig};
use anchordist::eval::evaluate::{baselines, EvalReport, Evaluator, LevelReport};
use anchordist::eval::figures::{error_against_distance, Axis};
use anchordist::eval::metrics::{BinErrors, DepthMetrics};
use anchordist::eval::svr::SvrModel;
use anchordist::files::write_atomic;
use anchordist::layers::Mode;
use anchordist::model::Model;
use anchordist::paths::check_output;
use anchordist::train::trainer::head_classes;
use anchordist::Threads;
use anyhow::Context;

/// Arguments of `anchordist eval`.
#[derive(clap::Args)]
pub struct Args {
    /// The model.
    #[arg(long)]
    weights: PathBuf,
    /// Dataset root in KITTI layout.
    #[arg(long)]
    data: PathBuf,
    /// Frames to evaluate (default: ImageSets/val.txt under --data if present, else all).
    #[arg(long)]
    split: Option<PathBuf>,
    /// Which protocol's rows the table shows: association, detection or both.
    #[arg(long, default_value = "both", value_parser = ["association", "detection", "both"])]
    protocol: String,
    /// Print one JSON object instead of the tables (`anchordist.metrics/1`, docs/schemas.md).
    #[arg(long)]
    json: bool,
    /// Folder for metrics.md, metrics.csv, bins.csv, metrics.json and the error figures
    /// (default: `runs/eval/<weights file name without extension>`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Detections scoring at least this count for precision and recall (AP uses every score).
    #[arg(long, default_value_t = 0.5, value_parser = super::values::fraction_0_1)]
    score_threshold: f64,
    /// An SVR baseline fitted by `anchordist baseline svr`, evaluated on the true 2D boxes
    /// beside the geometric baselines.
    #[arg(long, value_name = "svr.json")]
    svr: Option<PathBuf>,
    #[command(flatten)]
    bad_frames: super::values::BadFramesArg,
}

pub fn run(args: Args, threads: &Threads) -> anyhow::Result<()> {
    let out = args.out.clone().unwrap_or_else(|| {
        Path::new("runs/eval").join(args.weights.file_stem().unwrap_or_default())
    });
    let split = match &args.split {
        Some(s) if s.is_relative() && !s.exists() => Some(args.data.join(s)),
        Some(s) => Some(s.clone()),
        None => Some(args.data.join("ImageSets/val.txt")).filter(|p| p.exists()),
    };
    let mut inputs = vec![("--weights", args.weights.as_path())];
    inputs.extend(split.as_deref().map(|p| ("--split", p)));
    inputs.extend(args.svr.as_deref().map(|p| ("--svr", p)));
    check_output(("--out", &out), &inputs, &[("--data", &args.data)])?;
    let mut model = Model::load(&args.weights)?;
    if model.config.head.is_none() {
        anyhow::bail!("{} is not a detector", args.weights.display());
    }
    let svr = match &args.svr {
        Some(path) => {
            let svr = SvrModel::read(path)?;
            if !head_classes(&model).into_iter().any(|c| svr.estimates(c)) {
                anyhow::bail!(
                    "{}: the SVR estimates {} and the model detects none of them",
                    path.display(),
                    svr.classes.join(", ")
                );
            }
            Some(svr)
        }
        None => None,
    };
    let dataset = Dataset::open(
        &args.data,
        split.as_deref(),
        DatasetConfig {
            classes: head_classes(&model),
            ..DatasetConfig::default()
        },
    )?;
    let loader = eval_loader(dataset, &model, 0, args.bad_frames.max_bad_frames)?;
    // On stderr (indicatif's default, hidden when it is not a terminal): `--json` keeps stdout.
    let bar = indicatif::ProgressBar::new(loader.frames_per_epoch() as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} frames, {per_sec}, eta {eta}",
        )
        .context("progress bar template")?,
    );
    let (report, fps) = evaluate(
        &mut model,
        threads,
        &loader,
        args.score_threshold,
        svr,
        &|n| bar.inc(n as u64),
    )?;
    bar.finish_and_clear();
    super::report_bad_frames("evaluation", &loader);
    write_report(&out, &report, Some(fps))?;
    if args.json {
        outln!("{}", report.to_json(Some(fps)));
        return Ok(());
    }
    let table = metrics_table(&report, Some(fps));
    let lines: Vec<&str> = table
        .lines()
        .enumerate()
        .filter(|(i, l)| {
            *i < 2
                || match args.protocol.as_str() {
                    "association" => !l.starts_with("| detection"),
                    "detection" => l.starts_with("| detection"),
                    _ => true,
                }
        })
        .map(|(_, l)| l)
        .collect();
    outln!(
        "{} on {} frames of {} ({:.1} frames/s, network at batch 8, {} threads)",
        args.weights.display(),
        report.images,
        args.data.display(),
        fps,
        threads.count()
    );
    outln!();
    outln!("{}", lines.join("\n"));
    outln!();
    out!("{}", bins_table(&report));
    outln!("\nwrote {}", out.display());
    Ok(())
}

/// The metrics of every protocol and baseline as markdown: the model under the association
/// protocol and the detection protocol per difficulty (precision and recall at the score
/// threshold; AP all-point and over 40 recall points, each with its matching IoU), and the
/// baselines on the association protocol's objects; `fps` fills the model's FPS column.
pub fn metrics_table(r: &EvalReport, fps: Option<f64>) -> String {
    let mut s = format!("| protocol | objects | FPS | delta1 | delta2 | delta3 | AbsRel | SqRel | RMSE (m) | RMSE_log | precision (score >= {0}) | recall (score >= {0}) | AP all points, IoU 0.5 | AP R40, IoU 0.5 | AP R40, IoU 0.7 |\n", r.score_threshold);
    s += "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";
    let fps = fps.map_or("-".to_string(), |f| format!("{f:.1}"));
    let depth = |m: &DepthMetrics| {
        format!(
            "{} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.2} | {:.3}",
            m.count, m.delta1, m.delta2, m.delta3, m.abs_rel, m.sq_rel, m.rmse, m.rmse_log
        )
    };
    let (a, count_fps) = (&r.association, fps.as_str());
    let mut row = |name: &str, m: &DepthMetrics, fps: &str, det: Option<&LevelReport>| {
        let d = depth(m);
        let (count, rest) = d.split_once(" | ").expect("formatted above");
        let count = det.map_or(count.to_string(), |d| d.objects.to_string());
        let det = det.map_or("- | - | - | - | -".to_string(), |d| {
            format!(
                "{:.3} | {:.3} | {:.3} | {:.3} | {:.3}",
                d.precision, d.recall, d.ap_all_points_iou50, d.ap_r40_iou50, d.ap_r40_iou70
            )
        });
        s += &format!("| {name} | {count} | {fps} | {rest} | {det} |\n");
    };
    row("association", a, count_fps, None);
    for level in ["easy", "moderate", "hard"] {
        if let Some(d) = r.detection.get(level) {
            row(&format!("detection, {level}"), &d.depth, count_fps, Some(d));
        }
    }
    for (key, label) in baselines() {
        if let Some(m) = r.baselines.get(key) {
            row(label, m, "-", None);
        }
    }
    s
}

fn bins_of(r: &EvalReport) -> Vec<(&'static str, &[BinErrors])> {
    std::iter::once(("model", "model (association)"))
        .chain(baselines())
        .filter_map(|(key, label)| r.bins.get(key).map(|b| (label, b.as_slice())))
        .collect()
}

fn bin_name(b: &BinErrors) -> String {
    if b.hi.is_finite() {
        format!("{:.0}-{:.0} m", b.lo, b.hi)
    } else {
        format!("{:.0}+ m", b.lo)
    }
}

/// Mean absolute x and z errors (and the spread of the signed error) in distance bins, a
/// column pair per method.
pub fn bins_table(r: &EvalReport) -> String {
    let methods = bins_of(r);
    let Some((_, first)) = methods.first() else {
        return String::new();
    };
    let mut s = String::from("| true depth | objects |");
    for (label, _) in &methods {
        s += &format!(" {label}: x error (m) | z error (m) |");
    }
    s += "\n|---|---|";
    s += &"---|---|".repeat(methods.len());
    s += "\n";
    for (i, bin) in first.iter().enumerate() {
        s += &format!("| {} | {} |", bin_name(bin), bin.count);
        for (_, bins) in &methods {
            let b = &bins[i];
            s += &format!(
                " {:.2} ± {:.2} | {:.2} ± {:.2} |",
                b.x.mean_abs, b.x.std, b.z.mean_abs, b.z.std
            );
        }
        s += "\n";
    }
    s
}

/// Writes `metrics.md` (both tables), `metrics.csv` (a row per protocol and baseline),
/// `bins.csv` (a row per method and distance bin), `metrics.json`, and the error-against-
/// distance figures `x_error.png` and `z_error.png` (model and baselines) into `out`.
pub fn write_report(out: &Path, r: &EvalReport, fps: Option<f64>) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut csv = String::from(
        "method,protocol,level,objects,delta1,delta2,delta3,abs_rel,sq_rel,rmse,rmse_log,precision,recall,ap_all_points_iou50,ap_r40_iou50,ap_r40_iou70\n",
    );
    let depth = |m: &DepthMetrics| {
        format!(
            "{},{},{},{},{},{},{}",
            m.delta1, m.delta2, m.delta3, m.abs_rel, m.sq_rel, m.rmse, m.rmse_log
        )
    };
    let a = &r.association;
    csv += &format!("model,association,,{},{},,,,,\n", a.count, depth(a));
    for (level, d) in &r.detection {
        csv += &format!(
            "model,detection,{level},{},{},{},{},{},{},{}\n",
            d.objects,
            depth(&d.depth),
            d.precision,
            d.recall,
            d.ap_all_points_iou50,
            d.ap_r40_iou50,
            d.ap_r40_iou70
        );
    }
    for (key, m) in &r.baselines {
        csv += &format!("{key},association,,{},{},,,,,\n", m.count, depth(m));
    }
    let mut bins =
        String::from("method,lo_m,hi_m,objects,x_mean_abs,x_mean,x_std,z_mean_abs,z_mean,z_std\n");
    for (method, list) in &r.bins {
        for b in list {
            let hi = if b.hi.is_finite() {
                b.hi.to_string()
            } else {
                String::new()
            };
            bins += &format!(
                "{method},{},{hi},{},{},{},{},{},{},{}\n",
                b.lo, b.count, b.x.mean_abs, b.x.mean, b.x.std, b.z.mean_abs, b.z.mean, b.z.std
            );
        }
    }
    let methods = bins_of(r);
    for (axis, name) in [(Axis::X, "x"), (Axis::Z, "z")] {
        let figure = error_against_distance(
            &format!("{name} error against distance, {} images", r.images),
            &methods,
            axis,
        );
        super::save_png(&figure, &out.join(format!("{name}_error.png")))?;
    }
    let markdown = metrics_table(r, fps) + "\n" + &bins_table(r);
    let json = serde_json::to_string_pretty(&r.to_json(fps))? + "\n";
    for (name, text) in [
        ("metrics.md", markdown),
        ("metrics.csv", csv),
        ("bins.csv", bins),
        ("metrics.json", json),
    ] {
        let path = out.join(name);
        write_atomic(&path, text.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// The unaugmented, unshuffled loader of `dataset` at `model`'s input size, keeping up to
/// `cache_mb` MiB of resized frames for later epochs and failing when more than the fraction
/// `max_bad_frames` of them are bad.
pub fn eval_loader(
    dataset: Dataset,
    model: &Model,
    cache_mb: usize,
    max_bad_frames: f64,
) -> anyhow::Result<Loader> {
    let head = model
        .config
        .head
        .as_ref()
        .context("the model is not a detector")?;
    let size = InputSize::new(model.config.width as u32, model.config.height as u32)?;
    Ok(Loader::new(
        dataset,
        LoaderConfig {
            sizes: vec![size],
            augment: AugmentConfig::none(),
            shuffle: false,
            decode_threads: 1,
            distance_to: head.distance_to,
            cache_bytes: cache_mb.saturating_mul(1 << 20),
            max_bad_frames,
            ..LoaderConfig::default()
        },
    )?)
}

/// Evaluates `model` on one epoch of `loader` with detections of at least `score_threshold`
/// counted for precision and recall, and `svr` among the baselines when given; returns the
/// report and the network's frames per second (forward passes only, at the loader's batch
/// size). `progress` is told the number of frames of each batch once it is evaluated.
pub fn evaluate(
    model: &mut Model,
    threads: &Threads,
    loader: &Loader,
    score_threshold: f64,
    svr: Option<SvrModel>,
    progress: &dyn Fn(usize),
) -> anyhow::Result<(EvalReport, f64)> {
    let head = model
        .config
        .head
        .clone()
        .context("the model is not a detector")?;
    let input = (model.config.width, model.config.height);
    let mut evaluator = Evaluator::default();
    evaluator.operating_threshold = score_threshold;
    evaluator.svr = svr;
    let mut network_seconds = 0.0;
    for batch in loader.epoch(0)? {
        let batch = batch?;
        let start = Instant::now();
        let y = model
            .network
            .forward(threads, &batch.images, Mode::Inference)?;
        network_seconds += start.elapsed().as_secs_f64();
        for (b, t) in batch.targets.iter().enumerate() {
            evaluator.add_image(y, b, &head, t, input);
        }
        progress(batch.targets.len());
    }
    let report = evaluator.report();
    let fps = report.images as f64 / network_seconds.max(1e-9);
    Ok((report, fps))
}
