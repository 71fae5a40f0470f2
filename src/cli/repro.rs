//! `anchordist repro`: the ablation of METHOD.md §6. Trains every learned variant (2D anchors
//! without a distance prior, 2D anchors with their cluster's mean distance, anchor distance in
//! each format) for each k, and the "3D projection" network (Mousavian et al., 2017) at the
//! middle k, on the same data, seed and budget, evaluates them all on the validation split
//! beside the baselines (the geometric ones and the SVR, fitted on the training split's true
//! boxes into `svr.json`) and writes the tables and figures. Interrupted, it
//! resumes: a variant whose `model.adw` exists is not trained again, one with only a checkpoint
//! continues from it, and an existing `svr.json` is used as it is.

use std::path::{Path, PathBuf};

use anchordist::anchors::{compute_anchors, Anchors, DistanceFormat};
use anchordist::config::{DistancePrior, ModelConfig};
use anchordist::data::dataset::{Dataset, DatasetConfig};
use anchordist::data::geometry::DistanceTo;
use anchordist::data::kitti::ObjectClass;
use anchordist::data::sensor::SensorEffects;
use anchordist::eval::evaluate::{baselines, Estimate, EvalReport};
use anchordist::eval::figures::{
    birds_eye_panels, error_against_distance, rmse_against_fps, Axis, SpeedPoint,
};
use anchordist::eval::metrics::{BinErrors, DepthMetrics};
use anchordist::eval::run::{evaluate, EvalOptions};
use anchordist::eval::svr::{self, SvrModel};
use anchordist::files::write_atomic;
use anchordist::head::method::Method;
use anchordist::layers::Mode;
use anchordist::model::Model;
use anchordist::network::DetectorShape;
use anchordist::train::optim::AdamConfig;
use anchordist::train::setup::{loaders, run_steps, LoaderSetup};
use anchordist::train::trainer::TrainOptions;
use anchordist::Threads;
use anyhow::{bail, Context};

use super::save_png;
use super::train::train_with_progress;
use super::values;

/// Arguments of `anchordist repro`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset root in KITTI layout, with ImageSets/train.txt and ImageSets/val.txt.
    #[arg(long)]
    data: PathBuf,
    /// Output folder: anchors, one run folder per variant, tables and figures.
    #[arg(long)]
    out: PathBuf,
    /// Predictors per cell to train each variant with (3D proj: the middle one only).
    #[arg(long, value_delimiter = ',', default_value = "3,5,9")]
    ks: Vec<usize>,
    /// Distance formats of the anchor-distance variants.
    #[arg(long, value_delimiter = ',', default_value = "normal,log,squared")]
    formats: Vec<String>,
    /// Epochs of training per model: the budget every variant gets.
    #[arg(long, default_value_t = 1, value_parser = values::epochs)]
    epochs_per_model: u64,
    /// Also stop a model's training after this many minutes (a wall-clock cap: a model it
    /// stops has seen fewer images than the others, which the table then says).
    #[arg(long, value_parser = values::minutes)]
    minutes_per_model: Option<f64>,
    /// A detector cfg whose network shape (width multiplier, passthrough, input size) every
    /// variant takes; its head is replaced. Default: width 1/4 with passthrough at 416x128.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seed of initialisation, shuffling, augmentation and k-means.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Images per batch.
    #[arg(long, default_value_t = 8, value_parser = values::batch)]
    batch: usize,
    /// Adam's peak learning rate (half-cosine decay over the budget).
    #[arg(long, default_value_t = 1e-3, value_parser = values::finite_positive_f32)]
    lr: f32,
    /// MiB of resized training frames kept in memory, shared by every model's training.
    #[arg(long, default_value_t = 2048)]
    cache_mb: usize,
    #[command(flatten)]
    bad_frames: values::BadFramesArg,
}

/// One learned variant of §6.
#[derive(Debug, Clone, PartialEq)]
pub struct Variant {
    /// Predictors per cell.
    pub k: usize,
    /// The method variant.
    pub kind: Method,
    /// The distance format (the clustering's for anchor distance; normal for the baselines).
    pub format: DistanceFormat,
}

impl Variant {
    /// The row label of the published table.
    pub fn method(&self) -> String {
        match self.kind {
            Method::BoxNoPrior => "2D anchors, no distance prior".into(),
            Method::BoxMean => "2D anchors + average distance".into(),
            Method::AnchorDistance => format!("anchor distance ({})", self.format),
            Method::Projection3d => "3D proj (fitted 3D box)".into(),
        }
    }

    /// The run folder's name.
    pub fn folder(&self) -> String {
        match self.kind {
            Method::AnchorDistance => format!("k{}-anchor-distance-{}", self.k, self.format),
            kind => format!("k{}-{kind}", self.k),
        }
    }
}

/// Every variant for `ks` and anchor-distance `formats`, k by k, then the 3D-projection
/// network at the middle k (its 2D anchors are the box clusters of that k; one such network
/// is the published comparison, and the others' order is unchanged before it).
pub fn variants(ks: &[usize], formats: &[DistanceFormat]) -> Vec<Variant> {
    let mut out = Vec::new();
    for &k in ks {
        for kind in [Method::BoxNoPrior, Method::BoxMean] {
            out.push(Variant {
                k,
                kind,
                format: DistanceFormat::Normal,
            });
        }
        for &format in formats {
            out.push(Variant {
                k,
                kind: Method::AnchorDistance,
                format,
            });
        }
    }
    if let Some(&k) = ks.get(ks.len() / 2) {
        out.push(Variant {
            k,
            kind: Method::Projection3d,
            format: DistanceFormat::Normal,
        });
    }
    out
}

/// A trained and evaluated variant.
pub struct Outcome {
    /// The variant.
    pub variant: Variant,
    /// Its evaluation on the validation split.
    pub report: EvalReport,
    /// Frames per second of a batch-1 inference forward (median of 15 after 3 warm-up).
    pub fps: f64,
    /// Training steps it took.
    pub steps: u64,
}

fn base_shape(config: &Option<PathBuf>) -> anyhow::Result<(DetectorShape, usize, usize)> {
    let Some(path) = config else {
        let shape = DetectorShape {
            width_multiplier: 0.25,
            predictors: 5,
            classes: 1,
            passthrough: true,
            distance_uncertainty: false,
            box_3d: false,
        };
        return Ok((shape, 416, 128));
    };
    let text = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let config = ModelConfig::from_cfg_bytes(&text).with_context(|| path.display().to_string())?;
    let shape = config.detector_shape().with_context(|| {
        format!(
            "{}: not a darknet19 detector of `anchordist config`",
            path.display()
        )
    })?;
    Ok((shape, config.width, config.height))
}

fn anchors_for(
    out: &Path,
    objects: &[anchordist::anchors::AnchorObject],
    k: usize,
    format: DistanceFormat,
    seed: u64,
) -> anyhow::Result<Anchors> {
    let path = out.join("anchors").join(format!("k{k}-{format}.json"));
    if let Ok(text) = std::fs::read_to_string(&path) {
        return serde_json::from_str(&text).with_context(|| format!("{}", path.display()));
    }
    let anchors = compute_anchors(objects, k, format, seed)?;
    std::fs::create_dir_all(path.parent().expect("has a parent"))?;
    write_atomic(&path, serde_json::to_string_pretty(&anchors)?.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(anchors)
}

pub fn run(args: Args, threads: &Threads) -> anyhow::Result<()> {
    let config: Vec<_> = args
        .config
        .as_deref()
        .map(|p| ("--config", p))
        .into_iter()
        .collect();
    anchordist::paths::check_output(("--out", &args.out), &config, &[("--data", &args.data)])?;
    let formats: Vec<DistanceFormat> = args
        .formats
        .iter()
        .map(|f| {
            DistanceFormat::parse(f).with_context(|| {
                format!("--formats: {f:?} is not a distance format (normal, log, squared)")
            })
        })
        .collect::<anyhow::Result<_>>()?;
    if args.ks.is_empty() || args.ks.contains(&0) {
        bail!("--ks: give positive predictor counts, e.g. 3,5,9");
    }
    let train_split = args.data.join("ImageSets/train.txt");
    let val_split = args.data.join("ImageSets/val.txt");
    for split in [&train_split, &val_split] {
        if !split.exists() {
            bail!(
                "{} is missing: repro needs a train and a val split",
                split.display()
            );
        }
    }
    let (shape, width, height) = base_shape(&args.config)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let classes = vec![ObjectClass::Car];
    let train_set = Dataset::open(
        &args.data,
        Some(&train_split),
        DatasetConfig {
            classes: classes.clone(),
            ..DatasetConfig::default()
        },
    )?;
    let (objects, frames, _) =
        super::anchors::anchor_objects(&train_set, DistanceTo::BottomCentre, (1242, 375), None)?;
    outln!(
        "anchors from {} objects of {frames} training frames",
        objects.len()
    );
    let svr = svr_for(
        &args.out,
        &train_set,
        args.seed,
        args.bad_frames.max_bad_frames,
        threads,
    )?;
    let car = vec!["Car".to_string()];
    let mean_dimensions = super::mean_dimensions(&train_set, &car)
        .context("the mean dimensions of the training split's cars, for 3D proj")?;
    let all = variants(&args.ks, &formats);
    let mut outcomes = Vec::new();
    // One loader pair for every model, so that its frame cache spans them all.
    let mut shared: Option<(
        anchordist::data::loader::Loader,
        anchordist::data::loader::Loader,
    )> = None;
    for (n, variant) in all.iter().enumerate() {
        let anchors = anchors_for(&args.out, &objects, variant.k, variant.format, args.seed)?;
        let box_3d = (variant.kind == Method::Projection3d).then(|| mean_dimensions.clone());
        let head = variant
            .kind
            .head(&anchors, car.clone(), DistanceTo::BottomCentre, box_3d)?;
        let shape = DetectorShape {
            predictors: head.predictors(),
            classes: head.score_channels(),
            box_3d: head.box_3d.is_some(),
            ..shape
        };
        let config = ModelConfig::detector(&shape, width, height, head)?;
        let run = args.out.join("runs").join(variant.folder());
        outln!(
            "[{}/{}] {} k={} in {}",
            n + 1,
            all.len(),
            variant.method(),
            variant.k,
            run.display()
        );
        if shared.is_none() {
            let (train, val) = loaders(&LoaderSetup {
                data: &args.data,
                train_split: Some(train_split.clone()),
                val_split: Some(val_split.clone()),
                val_frames: usize::MAX,
                run: &args.out,
                config: &config,
                classes: classes.clone(),
                batch: args.batch,
                sizes: &[],
                augment: true,
                sensor: (SensorEffects::none(), 0.0),
                flip: 0.0,
                seed: args.seed,
                cache_mb: args.cache_mb,
                max_bad_frames: args.bad_frames.max_bad_frames,
            })?;
            shared = Some((train, val.expect("a val split")));
        }
        let (train, val) = shared.as_ref().expect("set above");
        let model_path = run.join("model.adw");
        if !model_path.exists() {
            let resume = run.join("last.adw").exists();
            let mut model = Model::new(config.clone(), args.seed)?;
            let steps = run_steps(args.epochs_per_model, train);
            let options = TrainOptions {
                epochs: args.epochs_per_model,
                adam: AdamConfig {
                    learning_rate: args.lr,
                    warmup_steps: 100.min(steps / 5),
                    cosine_steps: steps,
                    ..AdamConfig::default()
                },
                checkpoint_every: 100,
                time_budget: args.minutes_per_model.map(values::minutes_duration),
                ..TrainOptions::default()
            };
            train_with_progress(&mut model, threads, train, None, &run, &options, resume)?;
        }
        let mut model = Model::load(&model_path)?;
        if !is_model_of(&model.config, &config) {
            bail!(
                "{} is not the model of this variant (another --config, anchors or data?): \
                 move it away to retrain",
                model_path.display()
            );
        }
        let options = EvalOptions {
            svr: Some(svr.clone()),
            ..EvalOptions::default()
        };
        let report = evaluate(&mut model, threads, val, options, &mut |_| {})?.report;
        let fps = inference_fps(&mut model, threads)?;
        let steps = trained_steps(&run.join("metrics.jsonl"));
        let a = &report.association;
        outln!(
            "    delta1 {:.3} AbsRel {:.3} RMSE {:.2} m over {} objects ({} steps, {fps:.0} frames/s)",
            a.delta1, a.abs_rel, a.rmse, a.count, steps
        );
        outcomes.push(Outcome {
            variant: variant.clone(),
            report,
            fps,
            steps,
        });
    }
    if let Some((train, val)) = &shared {
        super::report_bad_frames("training", train);
        super::report_bad_frames("validation", val);
    }
    write_results(&args, &outcomes, &formats)
}

/// The SVR baseline of `out/svr.json`, fitted on the true boxes of `train_set` with `seed`
/// and written there if the file does not exist yet; an existing one of another seed is
/// refused.
fn svr_for(
    out: &Path,
    train_set: &Dataset,
    seed: u64,
    max_bad_frames: f64,
    threads: &Threads,
) -> anyhow::Result<SvrModel> {
    let path = out.join("svr.json");
    if path.exists() {
        let model = SvrModel::read(&path)?;
        if model.selection.seed != seed {
            bail!(
                "{} was fitted with seed {}, not --seed {seed}: move it away to fit it again",
                path.display(),
                model.selection.seed
            );
        }
        return Ok(model);
    }
    let (model, _) = svr::fit_dataset(train_set, seed, max_bad_frames, threads)
        .context("fitting the SVR baseline on the training split")?;
    write_atomic(&path, model.to_json()?.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    outln!(
        "SVR baseline: {} support vectors from {} training boxes (C {}, gamma {}, epsilon {})",
        model.support_vectors.len(),
        model.selection.fit_samples,
        model.params.c,
        model.params.gamma,
        model.params.epsilon
    );
    Ok(model)
}

/// Whether a trained model's configuration is `wanted`, allowing its anchors to differ in
/// the last digits (serde_json before `float_roundtrip` parsed numbers to within an ulp).
fn is_model_of(trained: &ModelConfig, wanted: &ModelConfig) -> bool {
    fn numbers(c: &ModelConfig) -> Vec<f64> {
        let Some(h) = &c.head else { return Vec::new() };
        let mut v = h.anchor_distances.clone();
        v.extend(h.prior_boxes.iter().flatten());
        if let DistancePrior::BoxMean(means) = &h.distance_prior {
            v.extend(means);
        }
        if let Some(b) = &h.box_3d {
            v.extend(b.mean_dimensions.iter().flatten());
        }
        v
    }
    let (a, b) = (numbers(trained), numbers(wanted));
    let close = a.len() == b.len()
        && a.iter()
            .zip(&b)
            .all(|(x, y)| (x - y).abs() <= 1e-12 * x.abs().max(y.abs()));
    let mut same_but_numbers = trained.clone();
    same_but_numbers.head.clone_from(&wanted.head);
    close && same_but_numbers == *wanted
}

/// Frames per second of `model`'s batch-1 inference forward at its input size: the median
/// of 15 timed forwards after 3 warm-up ones (evaluation's own rate mixes in the loader).
fn inference_fps(model: &mut Model, threads: &Threads) -> anyhow::Result<f64> {
    let (w, h) = (model.config.width, model.config.height);
    let x = anchordist::tensor::Tensor::from_vec(
        [1, 3, h, w],
        (0..3 * h * w).map(|i| (i % 251) as f32 / 251.0).collect(),
    )?;
    let mut times = Vec::with_capacity(15);
    for run in 0..18 {
        let start = std::time::Instant::now();
        model.network.forward(threads, &x, Mode::Inference)?;
        if run >= 3 {
            times.push(start.elapsed().as_secs_f64());
        }
    }
    times.sort_by(f64::total_cmp);
    Ok(1.0 / times[times.len() / 2])
}

/// The last step in a run's metrics log (0 if it has none).
fn trained_steps(log: &Path) -> u64 {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v["step"].as_u64())
        .max()
        .unwrap_or(0)
}

/// The ablation table in the published layout (association protocol), with the baselines
/// on the same objects.
pub fn ablation_table(outcomes: &[Outcome]) -> String {
    let mut s = String::from(
        "| method | FPS | k | delta1 | delta2 | AbsRel | SqRel | RMSE (m) | RMSE_log | objects | steps |\n",
    );
    s += "|---|---|---|---|---|---|---|---|---|---|---|\n";
    let row = |method: &str, fps: &str, k: &str, a: &DepthMetrics, steps: &str| {
        format!(
            "| {method} | {fps} | {k} | {:.3} | {:.3} | {:.3} | {:.3} | {:.2} | {:.3} | {} | {steps} |\n",
            a.delta1, a.delta2, a.abs_rel, a.sq_rel, a.rmse, a.rmse_log, a.count
        )
    };
    for o in outcomes {
        s += &row(
            &o.variant.method(),
            &format!("{:.0}", o.fps),
            &o.variant.k.to_string(),
            &o.report.association,
            &o.steps.to_string(),
        );
    }
    if let Some(first) = outcomes.first() {
        for (key, label) in baselines() {
            if let Some(m) = first.report.baselines.get(key) {
                s += &row(label, "-", "-", m, "-");
            }
        }
    }
    s
}

/// The detection protocol's moderate-difficulty metrics of every variant.
pub fn detection_table(outcomes: &[Outcome]) -> String {
    let mut s = String::from(
        "| method | k | precision | recall | AP all points, IoU 0.5 | AP R40, IoU 0.5 | AP R40, IoU 0.7 | delta1 | AbsRel | RMSE (m) | matched |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for o in outcomes {
        if let Some(d) = o.report.detection.get("moderate") {
            let m = &d.depth;
            s += &format!(
                "| {} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.2} | {} |\n",
                o.variant.method(),
                o.variant.k,
                d.precision,
                d.recall,
                d.ap_all_points_iou50,
                d.ap_r40_iou50,
                d.ap_r40_iou70,
                m.delta1,
                m.abs_rel,
                m.rmse,
                m.count
            );
        }
    }
    s
}

/// Mean absolute z error per distance bin of every variant of one k and the baselines.
fn bins_table(k: usize, methods: &[(String, &[BinErrors])]) -> String {
    let Some((_, first)) = methods.first() else {
        return String::new();
    };
    let mut s = format!("k = {k}: mean |z error| (m) by true depth\n\n| method |");
    for b in first.iter() {
        if b.hi.is_finite() {
            s += &format!(" {:.0}-{:.0} m |", b.lo, b.hi);
        } else {
            s += &format!(" {:.0}+ m |", b.lo);
        }
    }
    s += "\n|---|";
    s += &"---|".repeat(first.len());
    s += "\n| objects |";
    for b in first.iter() {
        s += &format!(" {} |", b.count);
    }
    s += "\n";
    for (name, bins) in methods {
        s += &format!("| {name} |");
        for b in bins.iter() {
            s += &format!(" {:.2} |", b.z.mean_abs);
        }
        s += "\n";
    }
    s
}

/// Mean |z error| of `bins` over objects in `[lo, hi)` metres of true depth.
fn mean_z_error(bins: &[BinErrors], lo: f64, hi: f64) -> f64 {
    let (sum, n) = bins
        .iter()
        .filter(|b| b.lo >= lo && b.hi <= hi)
        .fold((0.0, 0usize), |(s, n), b| {
            (s + b.z.mean_abs * b.count as f64, n + b.count)
        });
    sum / n.max(1) as f64
}

/// Whether a variant is one of the two 2D-anchor baselines of METHOD.md §6.
fn is_2d_anchors(kind: Method) -> bool {
    matches!(kind, Method::BoxNoPrior | Method::BoxMean)
}

/// For each k and format, whether anchor distance's `measure` is below both 2D-anchor
/// variants' (the lower of them), a line each and an overall line.
fn anchor_distance_below_2d(
    outcomes: &[Outcome],
    ks: &[usize],
    measure: impl Fn(&Outcome) -> f64,
    what: &str,
    against: &str,
) -> String {
    let mut s = String::new();
    let mut all = true;
    for &k in ks {
        let of_k: Vec<&Outcome> = outcomes.iter().filter(|o| o.variant.k == k).collect();
        let best_2d = of_k
            .iter()
            .filter(|o| is_2d_anchors(o.variant.kind))
            .map(|o| measure(o))
            .fold(f64::INFINITY, f64::min);
        for o in of_k
            .iter()
            .filter(|o| o.variant.kind == Method::AnchorDistance)
        {
            let held = measure(o) < best_2d;
            all &= held;
            s += &format!(
                "   - k = {k}, {}: {what} {:.2} m against {against} {:.2} m: {}\n",
                o.variant.format,
                measure(o),
                best_2d,
                verdict(held)
            );
        }
    }
    s + &format!("   - overall: {}\n", verdict(all))
}

fn verdict(held: bool) -> &'static str {
    if held {
        "**held**"
    } else {
        "**not held**"
    }
}

/// `(k, format, nearest anchor distance, farthest)`.
type AnchorRange = (usize, DistanceFormat, f64, f64);

/// Each published finding of METHOD.md §6 checked against the outcomes and the anchors: what
/// was compared and whether it held.
pub fn findings(outcomes: &[Outcome], anchor_ranges: &[AnchorRange]) -> String {
    let mut s = String::new();
    let ks: Vec<usize> = {
        let mut ks: Vec<usize> = outcomes
            .iter()
            .filter(|o| o.variant.kind != Method::Projection3d)
            .map(|o| o.variant.k)
            .collect();
        ks.dedup();
        ks
    };
    let rmse = |o: &Outcome| o.report.association.rmse;
    s += "1. Anchor distance has a lower RMSE than both 2D-anchor variants at every k:\n";
    s += &anchor_distance_below_2d(outcomes, &ks, rmse, "RMSE", "the better 2D variant's");
    // 2. Error falls as k grows.
    s += "2. The error falls as k grows (RMSE at each k, in the order given):\n";
    let mut all = true;
    // 3D proj is trained at one k only.
    let mut names: Vec<String> = outcomes
        .iter()
        .filter(|o| o.variant.kind != Method::Projection3d)
        .map(|o| o.variant.method())
        .collect();
    names.dedup();
    names.sort();
    names.dedup();
    for name in &names {
        let series: Vec<(usize, f64)> = outcomes
            .iter()
            .filter(|o| &o.variant.method() == name)
            .map(|o| (o.variant.k, rmse(o)))
            .collect();
        let held = series.windows(2).all(|w| w[1].1 < w[0].1);
        all &= held;
        let text: Vec<String> = series
            .iter()
            .map(|(k, r)| format!("k={k}: {r:.2} m"))
            .collect();
        s += &format!("   - {name}: {}: {}\n", text.join(", "), verdict(held));
    }
    s += &format!("   - overall: {}\n", verdict(all));
    s += "3. The error of anchor distance grows less with distance than the others' (mean |z \
          error| at 40 m and beyond minus that under 20 m, association protocol):\n";
    s += &anchor_distance_below_2d(outcomes, &ks, error_growth, "grows", "at least");
    // 4. The squared format spans the widest range.
    s += "4. The squared format spans the widest range of anchor distances (metres from the \
          nearest anchor to the farthest; their ratio in brackets):\n";
    let mut all = true;
    let mut ks_with_ranges: Vec<usize> = anchor_ranges.iter().map(|r| r.0).collect();
    ks_with_ranges.dedup();
    for k in ks_with_ranges {
        let of_k: Vec<&AnchorRange> = anchor_ranges.iter().filter(|r| r.0 == k).collect();
        let Some(squared) = of_k.iter().find(|r| r.1 == DistanceFormat::Squared) else {
            continue;
        };
        let span = |r: &AnchorRange| r.3 - r.2;
        let held = of_k
            .iter()
            .all(|r| r.1 == DistanceFormat::Squared || span(r) < span(squared));
        all &= held;
        let text: Vec<String> = of_k
            .iter()
            .map(|r| {
                format!(
                    "{} {:.1}-{:.1} m = {:.1} m ({:.2}x)",
                    r.1,
                    r.2,
                    r.3,
                    span(r),
                    r.3 / r.2
                )
            })
            .collect();
        s += &format!("   - k = {k}: {}: {}\n", text.join(", "), verdict(held));
    }
    s += &format!("   - overall: {}\n", verdict(all));
    if let Some(svr_rmse) = outcomes
        .first()
        .and_then(|o| o.report.baselines.get(svr::KEY))
        .map(|m| m.rmse)
    {
        s += "5. Anchor distance has a lower RMSE than the SVR on the true 2D boxes (Gokce et \
              al., 2015) at every k:\n";
        let mut all = true;
        for o in outcomes
            .iter()
            .filter(|o| o.variant.kind == Method::AnchorDistance)
        {
            let held = rmse(o) < svr_rmse;
            all &= held;
            s += &format!(
                "   - k = {}, {}: RMSE {:.2} m against the SVR's {svr_rmse:.2} m: {}\n",
                o.variant.k,
                o.variant.format,
                rmse(o),
                verdict(held)
            );
        }
        s += &format!("   - overall: {}\n", verdict(all));
    }
    if let Some(projection) = outcomes
        .iter()
        .find(|o| o.variant.kind == Method::Projection3d)
    {
        let k = projection.variant.k;
        s += &format!(
            "6. 3D proj's error grows with distance faster than anchor distance's (the growth of \
             3., at 3D proj's k = {k}):\n"
        );
        let mut all = true;
        for o in outcomes
            .iter()
            .filter(|o| o.variant.kind == Method::AnchorDistance && o.variant.k == k)
        {
            let (theirs, ours) = (error_growth(projection), error_growth(o));
            let held = theirs > ours;
            all &= held;
            s += &format!(
                "   - {}: 3D proj grows {theirs:.2} m against {ours:.2} m: {}\n",
                o.variant.format,
                verdict(held)
            );
        }
        s += &format!("   - overall: {}\n", verdict(all));
    }
    s
}

/// How much a variant's error grows with distance: its mean |z error| at 40 m and beyond
/// minus that under 20 m (association protocol).
fn error_growth(o: &Outcome) -> f64 {
    let bins = &o.report.bins["model"];
    mean_z_error(bins, 40.0, f64::INFINITY) - mean_z_error(bins, 0.0, 20.0)
}

fn write_results(
    args: &Args,
    outcomes: &[Outcome],
    formats: &[DistanceFormat],
) -> anyhow::Result<()> {
    let mut anchors_table = String::from(
        "| k | format | anchor distances (m) | span (m) | farthest / nearest |\n|---|---|---|---|---|\n",
    );
    let mut ranges = Vec::new();
    for &k in &args.ks {
        for &format in formats {
            let path = args.out.join("anchors").join(format!("k{k}-{format}.json"));
            let text = std::fs::read_to_string(&path)
                .with_context(|| format!("reading {}", path.display()))?;
            let anchors: Anchors =
                serde_json::from_str(&text).with_context(|| format!("{}", path.display()))?;
            let d: Vec<f64> = anchors
                .distance_clusters
                .iter()
                .map(|c| c.distance)
                .collect();
            let list: Vec<String> = d.iter().map(|x| format!("{x:.1}")).collect();
            let (near, far) = (
                d.first().copied().unwrap_or(0.0),
                d.last().copied().unwrap_or(0.0),
            );
            let range = far / near;
            ranges.push((k, format, near, far));
            anchors_table += &format!(
                "| {k} | {format} | {} | {:.1} | {range:.2} |\n",
                list.join(", "),
                far - near
            );
        }
    }
    let figures = args.out.join("figures");
    std::fs::create_dir_all(&figures).with_context(|| format!("creating {}", figures.display()))?;
    let mut bins_md = String::new();
    for &k in &args.ks {
        // 3D proj, trained at one k, is drawn beside every k's variants, as the baselines are.
        let mut methods: Vec<(String, &[BinErrors])> = outcomes
            .iter()
            .filter(|o| o.variant.k == k && o.variant.kind != Method::Projection3d)
            .chain(
                outcomes
                    .iter()
                    .filter(|o| o.variant.kind == Method::Projection3d),
            )
            .map(|o| (o.variant.method(), o.report.bins["model"].as_slice()))
            .collect();
        if let Some(o) = outcomes.iter().find(|o| o.variant.k == k) {
            for (key, label) in baselines() {
                if let Some(b) = o.report.bins.get(key) {
                    methods.push((label.to_string(), b.as_slice()));
                }
            }
        }
        bins_md += &bins_table(k, &methods);
        bins_md += "\n";
        // IPM's far errors (hundreds of metres where a box's bottom nears the horizon) put
        // the figures on a log axis, where every method's curve stays readable.
        let named: Vec<(&str, &[BinErrors])> =
            methods.iter().map(|(n, b)| (n.as_str(), *b)).collect();
        for (axis, name) in [(Axis::X, "x"), (Axis::Z, "z")] {
            let figure = error_against_distance(
                &format!("{name} error against distance, k = {k}"),
                &named,
                axis,
            );
            save_png(&figure, &figures.join(format!("{name}_error_k{k}.png")))?;
        }
    }
    let mut by_method: Vec<(String, Vec<SpeedPoint>)> = Vec::new();
    for o in outcomes {
        let point = SpeedPoint {
            k: o.variant.k,
            fps: o.fps,
            rmse: o.report.association.rmse,
        };
        match by_method.iter_mut().find(|(m, _)| *m == o.variant.method()) {
            Some((_, points)) => points.push(point),
            None => by_method.push((o.variant.method(), vec![point])),
        }
    }
    let named: Vec<(&str, Vec<SpeedPoint>)> = by_method
        .iter()
        .map(|(n, p)| (n.as_str(), p.clone()))
        .collect();
    save_png(
        &rmse_against_fps(
            "RMSE against frames per second (batch 1, one point per k)",
            &named,
        ),
        &figures.join("rmse_fps.png"),
    )?;
    // Bird's-eye views at the middle k of the first validation frames with several cars.
    let middle_k = args.ks[args.ks.len() / 2];
    let of_k: Vec<&Outcome> = outcomes
        .iter()
        .filter(|o| o.variant.k == middle_k)
        .collect();
    if let Some(first) = of_k.first() {
        let ids = anchordist::data::dataset::read_split(&args.data.join("ImageSets/val.txt"))?;
        let crowded = (0..first.report.images).filter(|&i| {
            first
                .report
                .association_estimates
                .iter()
                .filter(|e| e.image == i)
                .count()
                >= 4
        });
        let titles: Vec<String> = of_k
            .iter()
            .map(|o| o.variant.method())
            .chain(std::iter::once("IPM (true box)".to_string()))
            .collect();
        for image in crowded.take(3) {
            let mut methods: Vec<(&str, &[Estimate])> = of_k
                .iter()
                .zip(&titles)
                .map(|(o, t)| (t.as_str(), o.report.association_estimates.as_slice()))
                .collect();
            if let Some(ipm) = first.report.baseline_estimates.get("ipm") {
                methods.push((titles.last().expect("pushed").as_str(), ipm.as_slice()));
            }
            let id = ids.get(image).map_or(image.to_string(), String::clone);
            save_png(
                &birds_eye_panels(image, &methods, 20.0, 80.0),
                &figures.join(format!("bev_k{middle_k}_{id}.png")),
            )?;
        }
    }
    let table = ablation_table(outcomes);
    let detection = detection_table(outcomes);
    let checked = findings(outcomes, &ranges);
    let json: Vec<serde_json::Value> = outcomes
        .iter()
        .map(|o| {
            serde_json::json!({
                "method": o.variant.method(), "k": o.variant.k, "variant": o.variant.kind.name(),
                "format": o.variant.format.to_string(), "fps": o.fps, "steps": o.steps,
                "metrics": o.report.to_json(Some(o.fps)),
            })
        })
        .collect();
    let files = [
        ("ablation.md", table.clone()),
        ("detection.md", detection.clone()),
        ("anchors.md", anchors_table.clone()),
        ("bins.md", bins_md),
        ("findings.md", checked.clone()),
        ("results.json", serde_json::to_string_pretty(&json)? + "\n"),
    ];
    for (name, text) in files {
        let path = args.out.join(name);
        write_atomic(&path, text.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    outln!("\n{table}\n{detection}\n{anchors_table}\n{checked}");
    outln!("wrote {}", args.out.display());
    Ok(())
}
