//! The setup of a training run: the model it starts from, where its splits are, the training
//! loader (shuffled, augmented as asked, at the run's input sizes) and the validation loader
//! (unaugmented, in split order, at the model's own size), the loader an evaluation reads,
//! and the length of the learning-rate schedule.

use std::path::{Path, PathBuf};

use crate::boxes::ObjectClass;
use crate::config::ModelConfig;
use crate::data::augment::{AugmentConfig, Chance, InputSize, InputSizeError};
use crate::data::dataset::{read_split, Dataset, DatasetConfig, Repeats, DEFAULT_MAX_BAD_FRAMES};
use crate::data::kitti::DataError;
use crate::data::loader::{Loader, LoaderConfig, LoaderError};
use crate::data::sensor::SensorEffects;
use crate::model::{read_config, ConfigFileError, Model, ModelError};
use crate::train::trainer::head_classes;

/// Where the data for a run is and how to batch it.
#[derive(Clone, Debug)]
pub struct LoaderSetup<'a> {
    /// Dataset root.
    pub data: &'a Path,
    /// Training split, or every frame.
    pub train_split: Option<PathBuf>,
    /// Validation split, if any.
    pub val_split: Option<PathBuf>,
    /// At most this many validation frames.
    pub val_frames: usize,
    /// The run folder (the shortened validation split is written there).
    pub run: &'a Path,
    /// The model's configuration.
    pub config: &'a ModelConfig,
    /// Target classes.
    pub classes: Vec<ObjectClass>,
    /// Images per batch.
    pub batch: usize,
    /// Multi-resolution input sizes (empty: the configuration's).
    pub sizes: &'a [InputSize],
    /// Photometric augmentation on.
    pub augment: bool,
    /// Camera effects as augmentation, and the share of images that get them.
    pub sensor: (SensorEffects, f64),
    /// The share of images mirrored left to right (labels and camera with them).
    pub flip: f64,
    /// Zoom ([`AugmentConfig::zoom`]): the share of images zoomed and the largest focal
    /// length factor; only for a head with canonical distances.
    pub zoom: Chance,
    /// Seed.
    pub seed: u64,
    /// MiB of resized frames each loader keeps in memory.
    pub cache_mb: usize,
    /// The fraction of each loader's frames that may be bad.
    pub max_bad_frames: f64,
}

impl<'a> LoaderSetup<'a> {
    /// The loaders of a run of `config` on every frame of `data` for `classes`, without
    /// validation: batches of 8 at the configuration's input size, photometric augmentation
    /// on, no camera effects, no mirroring, seed 0, 4 GiB of cached frames per loader and
    /// [`DEFAULT_MAX_BAD_FRAMES`] bad frames, no zoom. Set the fields to change them.
    pub fn new(
        data: &'a Path,
        run: &'a Path,
        config: &'a ModelConfig,
        classes: Vec<ObjectClass>,
    ) -> Self {
        LoaderSetup {
            data,
            train_split: None,
            val_split: None,
            val_frames: 0,
            run,
            config,
            classes,
            batch: 8,
            sizes: &[],
            augment: true,
            sensor: (SensorEffects::none(), 0.0),
            flip: 0.0,
            zoom: Chance {
                probability: 0.0,
                strength: 1.0,
            },
            seed: 0,
            cache_mb: 4096,
            max_bad_frames: DEFAULT_MAX_BAD_FRAMES,
        }
    }
}

/// Why a run's loaders could not be built.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SetupError {
    /// The model configuration has no detection head.
    #[error("the configuration has no head")]
    NoHead,
    /// The configuration's input size is not one a loader can produce.
    #[error(transparent)]
    InputSize(#[from] InputSizeError),
    /// A split or the dataset could not be read.
    #[error(transparent)]
    Data(#[from] DataError),
    /// A loader could not be built as configured.
    #[error(transparent)]
    Loader(#[from] LoaderError),
    /// Zoom asked of a head whose distances are metric: it would learn that one apparent
    /// size has many distances.
    #[error(
        "zoom needs a head with canonical distances (`reference_focal` in its [anchor_distance] \
         section): a zoomed object looks nearer while its labelled distance stays"
    )]
    ZoomWithoutCanonicalCamera,
    /// The run folder or the shortened validation split could not be written.
    #[error("{action} {}: {error}", path.display())]
    Io {
        /// What was being done (`creating`, `writing`).
        action: &'static str,
        /// The file or folder.
        path: PathBuf,
        /// The system's error.
        error: std::io::Error,
    },
}

/// Why the model a run starts from could not be made; each names the files involved.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StartError {
    /// The configuration file could not be read.
    #[error(transparent)]
    ConfigFile(#[from] ConfigFileError),
    /// The model could not be built or loaded.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The configuration describes no detector.
    #[error("{} has no [anchor_distance] head: only detectors can be trained", config.display())]
    NoHead {
        /// The configuration file.
        config: PathBuf,
    },
    /// A class of the head is not a KITTI class.
    #[error("{}: every class of the head must be a KITTI class", config.display())]
    NotKittiClasses {
        /// The configuration file.
        config: PathBuf,
    },
    /// The initial model is of another network.
    #[error(
        "{} is not a model of {} (nor the same with distance log-variances added to its head)",
        init.display(),
        config.display()
    )]
    NotAModelOf {
        /// The initial model's file.
        init: PathBuf,
        /// The configuration file.
        config: PathBuf,
    },
}

/// The model a run of the detector configuration in the file `config` starts from: a fresh
/// one initialised from `seed`, or the weights of the model file `init`, which must be a
/// model of the same network or the same without distance log-variances
/// ([`Model::with_distance_uncertainty`]); its configuration is `config`'s either way.
pub fn initial_model(config: &Path, init: Option<&Path>, seed: u64) -> Result<Model, StartError> {
    let path = config;
    let config = read_config(path)?;
    let Some(head) = config.head.as_ref() else {
        return Err(StartError::NoHead {
            config: path.to_path_buf(),
        });
    };
    let classes = head.classes.len();
    let model = match init {
        None => Model::new(config, seed)?,
        Some(init) => {
            let start = Model::load(init)?;
            if start.config.network == config.network {
                Model {
                    config,
                    network: start.network,
                }
            } else {
                start
                    .with_distance_uncertainty(config)
                    .ok_or_else(|| StartError::NotAModelOf {
                        init: init.to_path_buf(),
                        config: path.to_path_buf(),
                    })?
            }
        }
    };
    if head_classes(&model).len() != classes {
        return Err(StartError::NotKittiClasses {
            config: path.to_path_buf(),
        });
    }
    Ok(model)
}

/// The split file `given`, else `default` under `data` if it exists. A relative `given` that
/// does not exist as it stands but does under `data` is taken from there.
pub fn split_under(data: &Path, given: &Option<PathBuf>, default: &str) -> Option<PathBuf> {
    match given {
        Some(p) if p.is_relative() && !p.exists() && data.join(p).exists() => Some(data.join(p)),
        Some(p) => Some(p.clone()),
        None => Some(data.join(default)).filter(|p| p.exists()),
    }
}

/// The training loader and, with a validation split and `val_frames` above 0, the validation
/// loader; the first `val_frames` ids of the validation split are written to
/// `run/val-split.txt`, the split the validation loader reads.
pub fn loaders(s: &LoaderSetup) -> Result<(Loader, Option<Loader>), SetupError> {
    let head = s.config.head.as_ref().ok_or(SetupError::NoHead)?;
    let zooms = s.augment && s.zoom.probability > 0.0 && s.zoom.strength > 1.0;
    if zooms && head.reference_focal.is_none() {
        return Err(SetupError::ZoomWithoutCanonicalCamera);
    }
    let dataset_config = DatasetConfig {
        classes: s.classes.clone(),
        ..DatasetConfig::default()
    };
    let dataset = Dataset::open(
        s.data,
        s.train_split.as_deref(),
        DatasetConfig {
            repeats: Repeats::Allowed,
            ..dataset_config.clone()
        },
    )?;
    let own_size = InputSize::new(s.config.width as u32, s.config.height as u32)?;
    let sizes = if s.sizes.is_empty() {
        vec![own_size]
    } else {
        s.sizes.to_vec()
    };
    let loader_config = LoaderConfig {
        batch_size: s.batch,
        sizes,
        augment: match s.augment {
            true => AugmentConfig {
                sensor: Chance {
                    probability: s.sensor.1,
                    strength: 0.0,
                },
                sensor_effects: s.sensor.0,
                flip: Chance {
                    probability: s.flip,
                    strength: 0.0,
                },
                zoom: s.zoom,
                ..AugmentConfig::default()
            },
            false => AugmentConfig::none(),
        },
        shuffle: true,
        seed: s.seed,
        decode_threads: 1,
        prefetch: 2,
        distance_to: head.distance_to,
        cache_bytes: s.cache_mb.saturating_mul(1 << 20),
        max_bad_frames: s.max_bad_frames,
    };
    let loader = Loader::new(dataset, loader_config.clone())?;
    let val = match s.val_split.as_ref().filter(|_| s.val_frames > 0) {
        Some(split) => {
            let mut ids = read_split(split, Repeats::Refused)?;
            ids.truncate(s.val_frames);
            std::fs::create_dir_all(s.run).map_err(|error| SetupError::Io {
                action: "creating",
                path: s.run.to_path_buf(),
                error,
            })?;
            let short = s.run.join("val-split.txt");
            crate::files::write_atomic(&short, (ids.join("\n") + "\n").as_bytes()).map_err(
                |error| SetupError::Io {
                    action: "writing",
                    path: short.clone(),
                    error,
                },
            )?;
            let dataset = Dataset::open(s.data, Some(&short), dataset_config)?;
            let config = LoaderConfig {
                sizes: vec![own_size],
                augment: AugmentConfig::none(),
                shuffle: false,
                ..loader_config
            };
            Some(Loader::new(dataset, config)?)
        }
        None => None,
    };
    Ok((loader, val))
}

/// The unaugmented, unshuffled loader of `dataset` at `model`'s input size, keeping up to
/// `cache_mb` MiB of resized frames for later epochs and failing when more than the fraction
/// `max_bad_frames` of them are bad.
pub fn eval_loader(
    dataset: Dataset,
    model: &Model,
    cache_mb: usize,
    max_bad_frames: f64,
) -> Result<Loader, SetupError> {
    let head = model.config.head.as_ref().ok_or(SetupError::NoHead)?;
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

/// The optimiser steps of `epochs` epochs of `loader`: the length of a learning-rate schedule
/// that decays over the whole run.
pub fn run_steps(epochs: u64, loader: &Loader) -> u64 {
    epochs.saturating_mul(loader.batches_per_epoch() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synth::{write_dataset, DatasetSpec};
    use crate::Threads;

    /// A synthetic dataset of 8 frames (4 train, 4 val) in a fresh folder, a run folder
    /// beside it, and the smallest committed detector configuration; removed when dropped.
    struct Fixture {
        dir: PathBuf,
        data: PathBuf,
        run: PathBuf,
        config: ModelConfig,
    }

    impl Fixture {
        fn new(name: &str) -> Fixture {
            let dir = std::env::temp_dir()
                .join(format!("anchordist-setup-{name}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            let spec = DatasetSpec {
                seed: 4,
                ..DatasetSpec::clean(8, 416, 128)
            };
            write_dataset(&dir.join("data"), &spec, &Threads::single(), &|| {}).unwrap();
            let cfg = include_str!("../../configs/anchordist-mult0.125-416x128.cfg");
            Fixture {
                data: dir.join("data"),
                run: dir.join("run"),
                config: ModelConfig::from_cfg(cfg).unwrap(),
                dir,
            }
        }

        /// Both default splits, 3 validation frames, batches of 2, flip and sensor
        /// augmentation.
        fn setup(&self) -> LoaderSetup<'_> {
            LoaderSetup {
                train_split: split_under(&self.data, &None, "ImageSets/train.txt"),
                val_split: split_under(&self.data, &None, "ImageSets/val.txt"),
                val_frames: 3,
                batch: 2,
                sensor: (SensorEffects::all(), 0.25),
                flip: 0.5,
                seed: 1,
                cache_mb: 0,
                max_bad_frames: 0.0,
                ..LoaderSetup::new(&self.data, &self.run, &self.config, vec![ObjectClass::Car])
            }
        }
    }

    impl Drop for Fixture {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }

    /// Asserts that `setup` with augmentation off builds, and builds an unaugmented training
    /// loader.
    fn assert_unaugmented_when_off(setup: LoaderSetup<'_>) {
        let plain = LoaderSetup {
            augment: false,
            ..setup
        };
        assert_eq!(
            loaders(&plain).unwrap().0.config().augment,
            AugmentConfig::none()
        );
    }

    #[test]
    fn the_train_loader_augments_as_asked_and_the_validation_loader_not_at_all() {
        let f = Fixture::new("augment");
        let (train, val) = loaders(&f.setup()).unwrap();
        let augment = &train.config().augment;
        assert_eq!(augment.flip.probability, 0.5);
        assert_eq!(augment.sensor.probability, 0.25);
        assert_eq!(augment.sensor_effects, SensorEffects::all());
        assert_eq!(augment.blur, AugmentConfig::default().blur);
        assert!(train.config().shuffle);
        let val = val.expect("a validation split");
        assert_eq!(val.config().augment, AugmentConfig::none());
        assert!(!val.config().shuffle);
        assert_eq!(val.config().sizes, vec![InputSize::new(416, 128).unwrap()]);
        // Without augmentation the training loader gets none either.
        assert_unaugmented_when_off(f.setup());
    }

    #[test]
    fn zoom_is_carried_for_canonical_distances_and_refused_for_metric_ones() {
        let f = Fixture::new("zoom");
        let zoom = Chance {
            probability: 0.5,
            strength: 1.5,
        };
        let (train, val) = loaders(&LoaderSetup { zoom, ..f.setup() }).unwrap();
        assert_eq!(train.config().augment.zoom, zoom);
        assert_eq!(val.unwrap().config().augment, AugmentConfig::none());
        let mut metric = f.config.clone();
        metric.head.as_mut().unwrap().reference_focal = None;
        let refused = loaders(&LoaderSetup {
            zoom,
            config: &metric,
            ..f.setup()
        });
        assert!(matches!(
            refused,
            Err(SetupError::ZoomWithoutCanonicalCamera)
        ));
        // Without augmentation nothing zooms, so nothing is refused.
        assert_unaugmented_when_off(LoaderSetup {
            zoom,
            config: &metric,
            ..f.setup()
        });
    }

    #[test]
    fn the_validation_split_is_shortened_into_the_run_folder() {
        let f = Fixture::new("val-split");
        let (_, val) = loaders(&f.setup()).unwrap();
        let full = read_split(&f.data.join("ImageSets/val.txt"), Repeats::Refused).unwrap();
        let short = read_split(&f.run.join("val-split.txt"), Repeats::Refused).unwrap();
        assert_eq!(short, full[..3]);
        assert_eq!(val.unwrap().frames_per_epoch(), 3);
        // No validation split: no validation loader and nothing written.
        let other = f.dir.join("other");
        let none = LoaderSetup {
            val_split: None,
            run: &other,
            ..f.setup()
        };
        assert!(loaders(&none).unwrap().1.is_none());
        assert!(!other.exists());
    }

    #[test]
    fn a_training_split_may_repeat_frames_and_a_validation_split_may_not() {
        let f = Fixture::new("repeats");
        let train = read_split(&f.data.join("ImageSets/train.txt"), Repeats::Refused).unwrap();
        let repeated = f.dir.join("repeated.txt");
        std::fs::write(
            &repeated,
            format!("{}\n", [&train[..], &train[..1]].concat().join("\n")),
        )
        .unwrap();
        let setup = LoaderSetup {
            train_split: Some(repeated.clone()),
            ..f.setup()
        };
        let (loader, _) = loaders(&setup).unwrap();
        assert_eq!(loader.frames_per_epoch(), train.len() + 1);
        let setup = LoaderSetup {
            val_split: Some(repeated.clone()),
            ..f.setup()
        };
        let Err(e) = loaders(&setup) else {
            panic!("a validation split with a repeated frame was accepted");
        };
        assert!(
            e.to_string().contains("is listed again (first on line 1)"),
            "{e}"
        );
    }

    #[test]
    fn the_default_setup_trains_on_every_frame_without_validation() {
        let f = Fixture::new("defaults");
        let (train, val) = loaders(&LoaderSetup::new(
            &f.data,
            &f.run,
            &f.config,
            vec![ObjectClass::Car],
        ))
        .unwrap();
        assert!(val.is_none());
        assert_eq!(train.frames_per_epoch(), 8);
        let c = train.config();
        assert_eq!(c.batch_size, 8);
        assert_eq!(c.sizes, vec![InputSize::new(416, 128).unwrap()]);
        assert_eq!(c.augment.flip.probability, 0.0);
        assert_eq!(c.augment.sensor_effects, SensorEffects::none());
        assert_eq!(c.augment.blur, AugmentConfig::default().blur);
        assert_eq!(c.max_bad_frames, DEFAULT_MAX_BAD_FRAMES);
        assert_eq!(c.cache_bytes, 4096 << 20);
    }

    #[test]
    fn a_run_starts_fresh_or_from_a_model_of_its_network() {
        let f = Fixture::new("start");
        let cfg = f.dir.join("detector.cfg");
        std::fs::write(&cfg, f.config.to_cfg()).unwrap();
        let fresh = initial_model(&cfg, None, 3).unwrap();
        assert_eq!(fresh.config, f.config);
        let init = f.dir.join("init.adw");
        Model::new(f.config.clone(), 9)
            .unwrap()
            .save(&init)
            .unwrap();
        let started = initial_model(&cfg, Some(&init), 3).unwrap();
        let loaded = Model::load(&init).unwrap();
        let (a, b) = (
            started.network.named_tensors(),
            loaded.network.named_tensors(),
        );
        assert!(a.iter().zip(&b).all(|(a, b)| a.values == b.values));
        assert_ne!(
            fresh.network.named_tensors()[0].values,
            started.network.named_tensors()[0].values
        );

        // A model of another network, a configuration without a head, a class KITTI lacks.
        let classifier = crate::model::small_classifier_config();
        let other = f.dir.join("classifier.adw");
        Model::new(classifier.clone(), 0)
            .unwrap()
            .save(&other)
            .unwrap();
        let e = initial_model(&cfg, Some(&other), 0).unwrap_err();
        assert!(matches!(e, StartError::NotAModelOf { .. }), "{e}");
        assert!(e.to_string().starts_with(&format!(
            "{} is not a model of {}",
            other.display(),
            cfg.display()
        )));
        let headless = f.dir.join("classifier.cfg");
        std::fs::write(&headless, classifier.to_cfg()).unwrap();
        let e = initial_model(&headless, None, 0).unwrap_err();
        assert!(matches!(e, StartError::NoHead { .. }), "{e}");
        let text = f.config.to_cfg();
        let bus = f.dir.join("bus.cfg");
        std::fs::write(&bus, text.replace("classes=Car", "classes=Bus")).unwrap();
        let e = initial_model(&bus, None, 0).unwrap_err();
        assert!(matches!(e, StartError::NotKittiClasses { .. }), "{e}");
        assert_eq!(
            e.to_string(),
            format!(
                "{}: every class of the head must be a KITTI class",
                bus.display()
            )
        );
    }

    #[test]
    fn a_split_is_found_under_the_data_folder_or_by_default() {
        let f = Fixture::new("split");
        let default = split_under(&f.data, &None, "ImageSets/train.txt");
        assert_eq!(default, Some(f.data.join("ImageSets/train.txt")));
        assert_eq!(split_under(&f.data, &None, "ImageSets/none.txt"), None);
        let relative = Some(PathBuf::from("ImageSets/val.txt"));
        assert_eq!(
            split_under(&f.data, &relative, "x"),
            Some(f.data.join("ImageSets/val.txt"))
        );
        let missing = Some(PathBuf::from("nowhere.txt"));
        assert_eq!(split_under(&f.data, &missing, "x"), missing);
    }

    #[test]
    fn a_schedule_over_the_run_counts_every_batch_of_every_epoch() {
        let f = Fixture::new("steps");
        // 4 training frames in batches of 2, and of 3 (the last batch short).
        let (train, _) = loaders(&f.setup()).unwrap();
        assert_eq!(run_steps(10, &train), 20);
        let three = LoaderSetup {
            batch: 3,
            ..f.setup()
        };
        assert_eq!(run_steps(10, &loaders(&three).unwrap().0), 20);
        assert_eq!(run_steps(u64::MAX, &train), u64::MAX);
    }
}
