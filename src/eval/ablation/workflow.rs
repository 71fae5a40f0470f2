//! The ablation's run: anchors, the SVR baseline, each variant trained (or resumed) and
//! evaluated, then the tables, results and figures written.

use std::path::{Path, PathBuf};

use super::figures::{draw, Curves};
use super::tables::{
    ablation_table, anchors_table, bins_tables, detection_table, findings, results_json, AnchorSpan,
};
use super::{variants, Ablation, AblationError, AblationEvent, AblationOptions, Outcome, Tables};
use crate::anchors::objects::labelled_objects;
use crate::anchors::{compute_anchors, AnchorObject, Anchors, DistanceFormat};
use crate::boxes::ObjectClass;
use crate::camera::DistanceTo;
use crate::config::{DistancePrior, ModelConfig};
use crate::data::dataset::{read_split, Dataset, DatasetConfig, Repeats};
use crate::data::loader::Loader;
use crate::eval::evaluate::Estimate;
use crate::eval::run::{evaluate, EvalOptions};
use crate::eval::svr::{self, SvrModel};
use crate::files::{write_atomic, write_png_atomic};
use crate::head::projection::mean_dimensions;
use crate::layers::Mode;
use crate::model::Model;
use crate::picture::figures::birds_eye_panels;
use crate::tensor::Tensor;
use crate::train::optim::AdamConfig;
use crate::train::setup::{loaders, run_steps, LoaderSetup};
use crate::train::trainer::{train, TrainOptions};
use crate::Threads;

/// Runs the ablation of `options` into `options.out` (see [the module](super)), telling
/// `on_event` how it goes. Writes `anchors/`, `svr.json`, `runs/<variant>/`, `ablation.md`,
/// `detection.md`, `anchors.md`, `bins.md`, `findings.md`, `results.json` and `figures/`.
pub fn run(
    options: &AblationOptions,
    threads: &Threads,
    on_event: &mut dyn FnMut(AblationEvent<'_>),
) -> Result<Ablation, AblationError> {
    let o = options;
    if o.ks.is_empty() || o.ks.contains(&0) {
        return Err(AblationError::Ks(o.ks.clone()));
    }
    let train_split = o.data.join("ImageSets/train.txt");
    let val_split = o.data.join("ImageSets/val.txt");
    for split in [&train_split, &val_split] {
        if !split.exists() {
            return Err(AblationError::MissingSplit(split.clone()));
        }
    }
    create_dir(&o.out)?;
    let classes = vec![ObjectClass::Car];
    let train_set = Dataset::open(
        &o.data,
        Some(&train_split),
        DatasetConfig {
            classes: classes.clone(),
            repeats: Repeats::Allowed,
            ..DatasetConfig::default()
        },
    )?;
    let (frames, mut bad) = train_set.all_labels()?;
    let objects = labelled_objects(
        &train_set,
        &frames,
        DistanceTo::BottomCentre,
        (1242, 375),
        None,
        &mut bad,
    )?;
    if !bad.is_empty() {
        on_event(AblationEvent::BadLabels(&bad));
    }
    bad.check(train_set.frames().len(), o.max_bad_frames)?;
    on_event(AblationEvent::Objects {
        objects: objects.len(),
        frames: frames.len(),
    });
    let svr = svr_for(o, &train_set, threads, on_event)?;
    let car = vec!["Car".to_string()];
    let dimensions = mean_dimensions(
        frames
            .iter()
            .flat_map(|(_, labels)| labels.objects.iter())
            .map(|o| (o.class.as_str(), o.dimensions)),
        &car,
    )?;
    let all = variants(&o.ks, &o.formats);
    let mut anchors = AnchorStore {
        out: &o.out,
        objects: &objects,
        seed: o.seed,
        known: Vec::new(),
    };
    let mut outcomes = Vec::new();
    // One loader pair for every model, so that its frame cache spans them all.
    let mut shared: Option<(Loader, Loader)> = None;
    for (index, variant) in all.iter().enumerate() {
        let config = variant.config(
            &o.network,
            anchors.get(variant.k, variant.format)?,
            &dimensions,
        )?;
        let run = o.out.join("runs").join(variant.folder());
        on_event(AblationEvent::Variant {
            index,
            count: all.len(),
            variant,
            run: &run,
        });
        if shared.is_none() {
            let (train, val) = loaders(&LoaderSetup {
                train_split: Some(train_split.clone()),
                val_split: Some(val_split.clone()),
                val_frames: usize::MAX,
                batch: o.batch,
                seed: o.seed,
                cache_mb: o.cache_mb,
                max_bad_frames: o.max_bad_frames,
                ..LoaderSetup::new(&o.data, &o.out, &config, classes.clone())
            })?;
            let val = val.expect("a validation split with every frame gives a loader");
            shared = Some((train, val));
        }
        let (train_loader, val) = shared.as_ref().expect("set above");
        let model_path = run.join("model.adw");
        if !model_path.exists() {
            train_variant(o, &config, threads, train_loader, &run, on_event)?;
        }
        let mut model = Model::load(&model_path)?;
        if !is_model_of(&model.config, &config) {
            return Err(AblationError::WrongModel(model_path));
        }
        let eval_options = EvalOptions {
            svr: Some(svr.clone()),
            ..EvalOptions::default()
        };
        let report = evaluate(&mut model, threads, val, eval_options, &mut |_| {})
            .map_err(|error| AblationError::Eval {
                model: model_path.clone(),
                error,
            })?
            .report;
        let fps = inference_fps(&mut model, threads).map_err(|error| AblationError::Timing {
            model: model_path.clone(),
            error,
        })?;
        let outcome = Outcome {
            variant: variant.clone(),
            report,
            fps,
            steps: trained_steps(&run.join("metrics.jsonl")),
        };
        on_event(AblationEvent::Evaluated(&outcome));
        outcomes.push(outcome);
    }
    if let Some((train, val)) = &shared {
        on_event(AblationEvent::BadFrames {
            what: "training",
            loader: train,
        });
        on_event(AblationEvent::BadFrames {
            what: "validation",
            loader: val,
        });
    }
    let mut spans = Vec::new();
    for &k in &o.ks {
        for &format in &o.formats {
            spans.push(AnchorSpan::of(k, format, anchors.get(k, format)?));
        }
    }
    write_figures(o, &outcomes)?;
    let tables = Tables {
        ablation: ablation_table(&outcomes),
        detection: detection_table(&outcomes),
        anchors: anchors_table(&spans),
        bins: bins_tables(&o.ks, &outcomes),
        findings: findings(&outcomes, &spans),
    };
    let t = &tables;
    for (name, text) in [
        ("ablation.md", &t.ablation),
        ("detection.md", &t.detection),
        ("anchors.md", &t.anchors),
        ("bins.md", &t.bins),
        ("findings.md", &t.findings),
        ("results.json", &results_json(&outcomes)),
    ] {
        write(&o.out.join(name), text.as_bytes())?;
    }
    Ok(Ablation { outcomes, tables })
}

/// Trains the variant of `config` into `run` for the ablation's budget, from its checkpoint
/// if it has one.
fn train_variant(
    o: &AblationOptions,
    config: &ModelConfig,
    threads: &Threads,
    loader: &Loader,
    run: &Path,
    on_event: &mut dyn FnMut(AblationEvent<'_>),
) -> Result<(), AblationError> {
    let resume = run.join("last.adw").exists();
    let mut model = Model::new(config.clone(), o.seed)?;
    let steps = run_steps(o.epochs_per_model, loader);
    let options = TrainOptions {
        epochs: o.epochs_per_model,
        adam: AdamConfig {
            learning_rate: o.learning_rate,
            warmup_steps: 100.min(steps / 5),
            cosine_steps: steps,
            ..AdamConfig::default()
        },
        checkpoint_every: 100,
        time_budget: o.time_per_model,
        ..TrainOptions::default()
    };
    train(
        &mut model,
        threads,
        loader,
        None,
        run,
        &options,
        resume,
        |event| on_event(AblationEvent::Training(event)),
    )
    .map_err(|error| AblationError::Train {
        run: run.to_path_buf(),
        error: Box::new(error),
    })?;
    Ok(())
}

/// The clusters of each k and format in `out/anchors/k{k}-{format}.json`: read from there
/// when the file exists, else clustered from `objects` with `seed` and written there.
struct AnchorStore<'a> {
    out: &'a Path,
    objects: &'a [AnchorObject],
    seed: u64,
    known: Vec<(usize, DistanceFormat, Anchors)>,
}

impl AnchorStore<'_> {
    fn get(&mut self, k: usize, format: DistanceFormat) -> Result<&Anchors, AblationError> {
        let found = self.known.iter().position(|a| (a.0, a.1) == (k, format));
        let index = match found {
            Some(i) => i,
            None => {
                let anchors = self.read_or_compute(k, format)?;
                self.known.push((k, format, anchors));
                self.known.len() - 1
            }
        };
        Ok(&self.known[index].2)
    }

    fn read_or_compute(&self, k: usize, format: DistanceFormat) -> Result<Anchors, AblationError> {
        let path = self.out.join("anchors").join(format!("k{k}-{format}.json"));
        let json = |error| AblationError::Json {
            path: path.clone(),
            error,
        };
        if let Ok(text) = std::fs::read_to_string(&path) {
            return serde_json::from_str(&text).map_err(json);
        }
        let anchors = compute_anchors(self.objects, k, format, self.seed)
            .map_err(|error| AblationError::Anchors { k, format, error })?;
        create_dir(&self.out.join("anchors"))?;
        let text = serde_json::to_string_pretty(&anchors).map_err(json)?;
        write(&path, text.as_bytes())?;
        Ok(anchors)
    }
}

/// The SVR baseline of `out/svr.json`, fitted on the true boxes of `train_set` with the
/// ablation's seed and written there if the file does not exist yet; an existing one of
/// another seed is refused.
fn svr_for(
    o: &AblationOptions,
    train_set: &Dataset,
    threads: &Threads,
    on_event: &mut dyn FnMut(AblationEvent<'_>),
) -> Result<SvrModel, AblationError> {
    let path = o.out.join("svr.json");
    if path.exists() {
        let model = SvrModel::read(&path).map_err(AblationError::Svr)?;
        if model.selection.seed != o.seed {
            return Err(AblationError::SvrSeed {
                path,
                fitted: model.selection.seed,
                seed: o.seed,
            });
        }
        return Ok(model);
    }
    let (model, _) = svr::fit_dataset(train_set, o.seed, o.max_bad_frames, threads)
        .map_err(AblationError::SvrFit)?;
    write(
        &path,
        model.to_json().map_err(AblationError::Svr)?.as_bytes(),
    )?;
    on_event(AblationEvent::SvrFitted(&model));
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
fn inference_fps(
    model: &mut Model,
    threads: &Threads,
) -> Result<f64, crate::network::ForwardError> {
    let (w, h) = (model.config.width, model.config.height);
    let x = Tensor::from_vec(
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

/// `figures/`: each k's x and z errors against distance, RMSE against frames per second, and
/// bird's-eye views at the middle k of the first validation frames with several cars.
fn write_figures(o: &AblationOptions, outcomes: &[Outcome]) -> Result<(), AblationError> {
    let figures = o.out.join("figures");
    let curves: Vec<Curves> = outcomes.iter().map(Curves::of).collect();
    draw(&figures, &o.ks, &curves)?;
    let middle_k = o.ks[o.ks.len() / 2];
    let of_k: Vec<&Outcome> = outcomes
        .iter()
        .filter(|o| o.variant.k == middle_k)
        .collect();
    let Some(first) = of_k.first() else {
        return Ok(());
    };
    let ids = read_split(&o.data.join("ImageSets/val.txt"), Repeats::Refused)?;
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
    Ok(())
}

pub(super) fn create_dir(path: &Path) -> Result<(), AblationError> {
    std::fs::create_dir_all(path).map_err(|error| AblationError::Io {
        action: "creating",
        path: path.to_path_buf(),
        error,
    })
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), AblationError> {
    write_atomic(path, bytes).map_err(|error| writing(path, error))
}

pub(super) fn save_png(image: &image::RgbImage, path: &Path) -> Result<(), AblationError> {
    write_png_atomic(path, image).map_err(|error| writing(path, error))
}

fn writing(path: &Path, error: std::io::Error) -> AblationError {
    AblationError::Io {
        action: "writing",
        path: PathBuf::from(path),
        error,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::ablation::Variant;
    use crate::head::method::Method;

    #[test]
    fn a_model_of_anchors_an_ulp_away_is_the_variants_but_not_one_of_another_k() {
        let objects: Vec<AnchorObject> = (0..30)
            .map(|i| AnchorObject {
                distance: 4.0 + 2.0 * i as f64,
                size: [0.3 / (1.0 + i as f64), 0.2 / (1.0 + i as f64)],
            })
            .collect();
        let dims = crate::head::Box3d {
            mean_dimensions: vec![[1.5, 1.6, 3.9]],
        };
        let base = super::super::BaseNetwork::default();
        let variant = |k| Variant {
            k,
            kind: Method::AnchorDistance,
            format: DistanceFormat::Log,
        };
        let anchors = compute_anchors(&objects, 2, DistanceFormat::Log, 0).unwrap();
        let wanted = variant(2).config(&base, &anchors, &dims).unwrap();
        let mut near = anchors.clone();
        let d = &mut near.distance_clusters[0].distance;
        *d = f64::from_bits(d.to_bits() + 1);
        let trained = variant(2).config(&base, &near, &dims).unwrap();
        assert_ne!(trained, wanted);
        assert!(is_model_of(&trained, &wanted));
        let three = compute_anchors(&objects, 3, DistanceFormat::Log, 0).unwrap();
        let other = variant(3).config(&base, &three, &dims).unwrap();
        assert!(!is_model_of(&other, &wanted));
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("anchordist-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn anchors_are_written_once_read_back_the_same_and_a_broken_file_is_named() {
        let dir = scratch("anchor-store");
        let objects: Vec<AnchorObject> = (0..20)
            .map(|i| AnchorObject {
                distance: 3.0 + 3.0 * i as f64,
                size: [0.2, 0.1],
            })
            .collect();
        let store = || AnchorStore {
            out: &dir,
            objects: &objects,
            seed: 0,
            known: Vec::new(),
        };
        let computed = store().get(2, DistanceFormat::Squared).unwrap().clone();
        let path = dir.join("anchors/k2-squared.json");
        assert!(path.exists());
        // Another run reads the file, even with no objects to cluster.
        let read = AnchorStore {
            objects: &[],
            ..store()
        }
        .get(2, DistanceFormat::Squared)
        .unwrap()
        .clone();
        assert_eq!(read, computed);
        std::fs::write(&path, "{\"format\": ").unwrap();
        let err = store().get(2, DistanceFormat::Squared).unwrap_err();
        assert!(matches!(err, AblationError::Json { .. }), "{err}");
        assert!(err.to_string().contains("k2-squared.json"), "{err}");
        let too_few = store().get(30, DistanceFormat::Log).unwrap_err();
        assert!(
            matches!(too_few, AblationError::Anchors { k: 30, .. }),
            "{too_few}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_run_without_ks_or_a_split_is_refused_before_writing() {
        let dir = scratch("ablation-refusals");
        std::fs::create_dir_all(dir.join("data/ImageSets")).unwrap();
        std::fs::write(dir.join("data/ImageSets/train.txt"), "000000\n").unwrap();
        let options = |ks: Vec<usize>| AblationOptions {
            data: dir.join("data"),
            out: dir.join("out"),
            ks,
            formats: vec![DistanceFormat::Squared],
            network: super::super::BaseNetwork::default(),
            epochs_per_model: 1,
            time_per_model: None,
            seed: 0,
            batch: 2,
            learning_rate: 1e-3,
            cache_mb: 0,
            max_bad_frames: 0.0,
        };
        let threads = Threads::single();
        for ks in [vec![], vec![2, 0]] {
            let err = run(&options(ks), &threads, &mut |_| {}).err().unwrap();
            assert!(matches!(err, AblationError::Ks(_)), "{err}");
        }
        let err = run(&options(vec![1]), &threads, &mut |_| {}).err().unwrap();
        assert!(
            matches!(&err, AblationError::MissingSplit(p) if p.ends_with("ImageSets/val.txt")),
            "{err}"
        );
        assert!(!dir.join("out").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_steps_of_a_run_are_the_last_of_its_log() {
        let dir = scratch("steps");
        let log = dir.join("metrics.jsonl");
        std::fs::write(&log, "{\"step\":3}\nnot json\n{\"step\":12}\n{\"val\":1}\n").unwrap();
        assert_eq!(trained_steps(&log), 12);
        assert_eq!(trained_steps(&dir.join("none.jsonl")), 0);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
