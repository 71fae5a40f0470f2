//! Training checkpoints: `.adw` files like any model, whose metadata also holds the training
//! progress and whose tensors also hold the optimiser's state. The names are a convention on
//! top of the format (FORMAT.md, section "Tag 3: metadata"); this module keeps them in one
//! place so that the trainer that writes a checkpoint and the one that resumes from it agree.
//!
//! ```
//! use anchordist_weights::checkpoint::{optim_name, TrainState};
//! use anchordist_weights::{Tensor, WeightFile};
//!
//! let mut file = WeightFile::new("[net]\n");
//! file.tensors.push(Tensor::from_f32("head.conv.bias", vec![2], &[0.1, 0.2]).unwrap());
//! file.tensors.push(
//!     Tensor::from_f32(optim_name("adam_m", "head.conv.bias"), vec![2], &[0.0, 0.0]).unwrap(),
//! );
//! let state = TrainState { step: 900, epoch: 3, rng_state: vec![7; 32], learning_rate: 1e-3 };
//! state.store(&mut file);
//!
//! let read = WeightFile::from_bytes(&file.to_bytes().unwrap()).unwrap();
//! assert_eq!(TrainState::from_file(&read).unwrap(), state);
//! ```

use crate::adw::{AdwReader, MetaRef, MetaValue, WeightFile};

/// Metadata key of the number of optimiser steps taken (`U64`).
pub const STEP: &str = "train.step";
/// Metadata key of the number of epochs completed (`U64`).
pub const EPOCH: &str = "train.epoch";
/// Metadata key of the random generator's serialised state (`BYTES`).
pub const RNG_STATE: &str = "train.rng_state";
/// Metadata key of the learning rate at the last step (`F64`).
pub const LEARNING_RATE: &str = "train.learning_rate";
/// Prefix of the optimiser's state tensors: `optim.<slot>.<parameter name>`.
pub const OPTIM_PREFIX: &str = "optim.";

/// The name of optimiser slot `slot` (e.g. `adam_m`) for parameter `param` (e.g.
/// `backbone.0.conv.weight`): `optim.adam_m.backbone.0.conv.weight`.
pub fn optim_name(slot: &str, param: &str) -> String {
    format!("{OPTIM_PREFIX}{slot}.{param}")
}

/// The slot and parameter of an optimiser tensor's name, or `None` for a model parameter.
/// Slots contain no `.`; parameter names may.
///
/// ```
/// use anchordist_weights::checkpoint::split_optim_name;
/// assert_eq!(split_optim_name("optim.adam_v.backbone.0.conv.weight"), Some(("adam_v", "backbone.0.conv.weight")));
/// assert_eq!(split_optim_name("backbone.0.conv.weight"), None);
/// ```
pub fn split_optim_name(name: &str) -> Option<(&str, &str)> {
    name.strip_prefix(OPTIM_PREFIX)?.split_once('.')
}

/// Why a file's training state could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum CheckpointError {
    /// A key of the training state is absent.
    #[error(
        "the file has no `{key}` metadata: it is a model, not a training checkpoint; resume \
         from a checkpoint that training saved, or start a new training from this model"
    )]
    Missing {
        /// The missing key.
        key: &'static str,
    },
    /// A key of the training state holds the wrong type.
    #[error("metadata `{key}` is {found}, but a training checkpoint stores it as {expected}")]
    WrongType {
        /// The key.
        key: &'static str,
        /// The type the convention gives it.
        expected: &'static str,
        /// The type in the file.
        found: &'static str,
    },
}

/// The training progress a checkpoint keeps besides tensors.
#[derive(Clone, Debug)]
pub struct TrainState {
    /// Optimiser steps taken.
    pub step: u64,
    /// Epochs completed.
    pub epoch: u64,
    /// The random generator's state, in whatever encoding the trainer uses.
    pub rng_state: Vec<u8>,
    /// The learning rate at the last step.
    pub learning_rate: f64,
}

/// Compares the learning rate by bit pattern, so that a state equals itself after a round trip.
impl PartialEq for TrainState {
    fn eq(&self, o: &Self) -> bool {
        (
            self.step,
            self.epoch,
            &self.rng_state,
            self.learning_rate.to_bits(),
        ) == (o.step, o.epoch, &o.rng_state, o.learning_rate.to_bits())
    }
}

fn type_name(v: MetaRef<'_>) -> &'static str {
    match v {
        MetaRef::U64(_) => "U64",
        MetaRef::I64(_) => "I64",
        MetaRef::F64(_) => "F64",
        MetaRef::Str(_) => "STR",
        MetaRef::Bytes(_) => "BYTES",
    }
}

impl TrainState {
    /// Sets the four metadata entries, replacing earlier values.
    pub fn store(&self, file: &mut WeightFile) {
        let m = &mut file.metadata;
        m.insert(STEP.into(), MetaValue::U64(self.step));
        m.insert(EPOCH.into(), MetaValue::U64(self.epoch));
        m.insert(RNG_STATE.into(), MetaValue::Bytes(self.rng_state.clone()));
        m.insert(LEARNING_RATE.into(), MetaValue::F64(self.learning_rate));
    }

    /// The training state in an owned file.
    pub fn from_file(file: &WeightFile) -> Result<Self, CheckpointError> {
        Self::from_meta(|k| file.metadata.get(k).map(MetaValue::as_ref))
    }

    /// The training state in a parsed file.
    pub fn from_reader(file: &AdwReader<'_>) -> Result<Self, CheckpointError> {
        Self::from_meta(|k| file.meta(k))
    }

    fn from_meta<'a>(get: impl Fn(&str) -> Option<MetaRef<'a>>) -> Result<Self, CheckpointError> {
        let value = |key: &'static str| get(key).ok_or(CheckpointError::Missing { key });
        let wrong = |key, expected, v| CheckpointError::WrongType {
            key,
            expected,
            found: type_name(v),
        };
        let u64_at = |key| match value(key)? {
            MetaRef::U64(n) => Ok(n),
            v => Err(wrong(key, "U64", v)),
        };
        Ok(TrainState {
            step: u64_at(STEP)?,
            epoch: u64_at(EPOCH)?,
            rng_state: match value(RNG_STATE)? {
                MetaRef::Bytes(b) => b.to_vec(),
                v => return Err(wrong(RNG_STATE, "BYTES", v)),
            },
            learning_rate: match value(LEARNING_RATE)? {
                MetaRef::F64(x) => x,
                v => return Err(wrong(LEARNING_RATE, "F64", v)),
            },
        })
    }
}
