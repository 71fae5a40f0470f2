//! `anchordist debug`: internals for checking other implementations against this one.
//! `debug dump` writes one training step on a fixed batch ([`anchordist::train::debug`]) as
//! a safetensors file.

use std::path::PathBuf;

use anchordist::data::augment::{AugmentConfig, Chance};
use anchordist::head::loss::LossWeights;
use anchordist::model::Model;
use anchordist::paths::check_replace;
use anchordist::train::debug::dump_step;
use anchordist::Threads;
use anyhow::Context;

use super::data_args::ModelFrames;
use super::values;

/// Arguments of `anchordist debug`: one of its subcommands.
pub type Args = super::Subcommands<Debug>;

#[derive(clap::Subcommand)]
pub enum Debug {
    /// One training step on the first --frames frames, unaugmented and in order, as a
    /// safetensors file: `images`, `inference_output` (running statistics), `output` (the
    /// training forward's raw head output), `layer.{i}` (every layer's output of that
    /// forward), `output_grad`, `grad.{parameter}` for every
    /// parameter and `running.{layer}.bn.running_mean|var` after the step's forward; the
    /// metadata holds the loss terms (`terms`), the ground truth (`truth`), the frame ids
    /// (`frames`), each image's photometric changes (`augmentations`) and the model's
    /// configuration (`config`), as JSON and cfg text.
    #[command(mut_args(super::help_of(
        "split",
        "Split file of the frames (default: every labelled frame, sorted); a relative path \
         not found from here is looked for under --data"
    )))]
    Dump {
        #[command(flatten)]
        inputs: ModelFrames,
        /// Frames in the batch.
        #[arg(long, default_value_t = 2)]
        frames: usize,
        /// Augment the frames as training does by default (photometric changes, and those of
        /// --flip and --zoom), drawn from this seed; the metadata's `augmentations` says what
        /// each image got. Default: none.
        #[arg(long, value_name = "SEED")]
        augment_seed: Option<u64>,
        /// With --augment-seed: the share of frames mirrored (as `train --flip`).
        #[arg(long, default_value_t = 0.0, value_name = "P", requires = "augment_seed", value_parser = values::fraction_0_1)]
        flip: f64,
        /// With --augment-seed: the largest zoom factor (as `train --zoom`).
        #[arg(long, default_value_t = 1.0, value_name = "S", requires = "augment_seed", value_parser = values::zoom_factor)]
        zoom: f64,
        /// With --augment-seed: the share of frames zoomed.
        #[arg(long, default_value_t = 0.5, value_name = "P", value_parser = values::fraction_0_1)]
        zoom_p: f64,
        /// The safetensors file to write.
        #[arg(long)]
        out: PathBuf,
        /// Overwrite --out if it exists.
        #[arg(long)]
        force: bool,
    },
}

pub fn run(args: Args, threads: &Threads) -> anyhow::Result<()> {
    let Debug::Dump {
        inputs,
        frames,
        augment_seed,
        flip,
        zoom,
        zoom_p,
        out,
        force,
    } = args.command;
    let augment = augment_seed.map(|seed| {
        let config = AugmentConfig {
            flip: Chance {
                probability: flip,
                strength: 0.0,
            },
            zoom: Chance {
                probability: zoom_p,
                strength: zoom,
            },
            ..AugmentConfig::default()
        };
        (config, seed)
    });
    let split = inputs.split_file(None);
    inputs.check_output(&out, split.as_deref(), &[])?;
    let ModelFrames { weights, data, .. } = inputs;
    check_replace(&out, "a dump", force)?;
    let mut model = Model::load(&weights)?;
    let dump = dump_step(
        &mut model,
        &data,
        split.as_deref(),
        frames,
        augment,
        &LossWeights::default(),
        threads,
    )
    .with_context(|| {
        format!(
            "dumping a step of {} on {}",
            weights.display(),
            data.display()
        )
    })?;
    dump.save(&out, model.config.to_cfg())?;
    let t = &dump.terms;
    outln!(
        "wrote {} ({} frames, loss {:.6}: box {:.6}, distance {:.6}, objectness {:.6}, background {:.6}, class {:.6}, uncertainty {:.6})",
        out.display(),
        dump.frames.len(),
        t.total(),
        t.bbox,
        t.distance,
        t.objectness,
        t.no_objectness,
        t.class,
        t.uncertainty
    );
    Ok(())
}
