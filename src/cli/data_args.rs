//! The options of every command that reads a dataset in KITTI layout ([`DataArgs`]).

use std::path::{Path, PathBuf};

use anchordist::boxes::ObjectClass;
use anchordist::camera::DistanceTo;
use anchordist::data::dataset::{Dataset, DatasetConfig, ImageLimits};
use anchordist::data::loader::Loader;
use anchordist::model::Model;
use anchordist::train::setup::{eval_loader, split_under};
use anchordist::train::trainer::head_classes;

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
    pub classes: Vec<ObjectClass>,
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
        let split = self
            .split
            .as_ref()
            .and_then(|_| split_under(&self.data, &self.split, ""));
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

/// `--weights`, `--data` and `--split` of the commands that run a model over frames of a
/// dataset (`adapt`, `calibrate`, `eval`, `debug dump`). What the frames are for, and which
/// they are by default, is each command's to say in its help (`mut_args` with
/// [`super::help_of`]).
#[derive(clap::Args)]
pub struct ModelFrames {
    /// The model (`.adw`).
    #[arg(long)]
    pub weights: PathBuf,
    /// Dataset root in KITTI layout.
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// A split file of the frame ids; a relative path not found from here is looked for under
    /// --data.
    #[arg(long, value_name = "FILE")]
    pub split: Option<PathBuf>,
}

impl ModelFrames {
    /// The split file to read: --split, looked for under --data when a relative path is not
    /// found from here ([`split_under`]); without --split, `default` under --data if that
    /// exists, and with no `default` none (every frame).
    pub fn split_file(&self, default: Option<&str>) -> Option<PathBuf> {
        match default {
            Some(default) => split_under(&self.data, &self.split, default),
            None => self
                .split
                .as_ref()
                .and_then(|_| split_under(&self.data, &self.split, "")),
        }
    }

    /// The unaugmented, unshuffled loader ([`eval_loader`]) of the frames of `split` (all
    /// with none), reading the objects of the classes `model` detects, failing when more than
    /// the fraction `max_bad_frames` of them are bad.
    pub fn eval_loader(
        &self,
        model: &Model,
        split: Option<&Path>,
        max_bad_frames: f64,
    ) -> anyhow::Result<Loader> {
        let config = DatasetConfig {
            classes: head_classes(model),
            ..DatasetConfig::default()
        };
        let dataset = Dataset::open(&self.data, split, config)?;
        Ok(eval_loader(dataset, model, 0, max_bad_frames)?)
    }

    /// Refuses `out` (`--out`) over the model, the split file `split`, one of `more` inputs or
    /// the dataset.
    pub fn check_output(
        &self,
        out: &Path,
        split: Option<&Path>,
        more: &[anchordist::paths::Role<'_>],
    ) -> anyhow::Result<()> {
        let mut inputs = vec![("--weights", self.weights.as_path())];
        inputs.extend(split.map(|p| ("--split", p)));
        inputs.extend_from_slice(more);
        anchordist::paths::check_output(("--out", out), &inputs, &[("--data", &self.data)])?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_split_is_looked_for_under_data_and_defaults_only_when_asked() {
        let data = std::env::temp_dir().join(format!("anchordist-frames-{}", std::process::id()));
        let val = data.join("ImageSets/val.txt");
        let _ = std::fs::remove_dir_all(&data);
        std::fs::create_dir_all(val.parent().unwrap()).unwrap();
        std::fs::write(&val, "000000\n").unwrap();
        let frames = |split: Option<&str>| ModelFrames {
            weights: data.join("m.adw"),
            data: data.clone(),
            split: split.map(PathBuf::from),
        };
        assert_eq!(frames(None).split_file(None), None);
        let default = Some("ImageSets/val.txt");
        assert_eq!(frames(None).split_file(default), Some(val.clone()));
        let given = frames(Some("ImageSets/val.txt"));
        assert_eq!(given.split_file(None), Some(val.clone()));
        let absent = frames(Some("no/such.txt"));
        assert_eq!(
            absent.split_file(default),
            Some(PathBuf::from("no/such.txt"))
        );
        let outside = data.with_extension("split.txt");
        std::fs::write(&outside, "000000\n").unwrap();
        let over_split = frames(None).check_output(&outside, Some(&outside), &[]);
        let e = over_split.unwrap_err().to_string();
        assert!(e.contains("--split"), "{e}");
        let over_more = frames(None).check_output(&outside, None, &[("--svr", &outside)]);
        let e = over_more.unwrap_err().to_string();
        assert!(e.contains("--svr"), "{e}");
        assert!(frames(None)
            .check_output(&data.join("../elsewhere.adw"), Some(&outside), &[])
            .is_ok());
        let _ = std::fs::remove_file(&outside);
        let _ = std::fs::remove_dir_all(&data);
    }
}
