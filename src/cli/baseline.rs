//! `anchordist baseline`: fits the learned baselines of the published comparison.

use std::path::PathBuf;

use anchordist::eval::svr::{fit_dataset, MAX_FIT_SAMPLES};
use anchordist::files::write_atomic;
use anchordist::paths::check_replace;
use anyhow::Context;

use super::dataset::DataArgs;

/// Arguments of `anchordist baseline`: one of its subcommands.
pub type Args = super::Subcommands<What>;

#[derive(clap::Subcommand)]
pub enum What {
    /// Support-vector regression of the depth from the 2D box (Gokce et al., 2015), fitted on
    /// the true boxes of the split's objects, its C, gamma and epsilon chosen on held-out
    /// frames; `eval --svr` evaluates it.
    Svr {
        #[command(flatten)]
        data: DataArgs,
        /// The model file to write.
        #[arg(long, value_name = "svr.json")]
        out: PathBuf,
        /// Seed of the held-out frames and of the subsample fitted.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Replace an existing --out.
        #[arg(long)]
        force: bool,
        #[command(flatten)]
        bad_frames: super::values::BadFramesArg,
    },
}

pub fn run(args: Args, threads: &anchordist::Threads) -> anyhow::Result<()> {
    match args.command {
        What::Svr {
            data,
            out,
            seed,
            force,
            bad_frames,
        } => {
            data.check_output("--out", &out)?;
            check_replace(&out, "a file", force)?;
            let dataset = data.open()?;
            let (model, bad) = fit_dataset(&dataset, seed, bad_frames.max_bad_frames, threads)
                .with_context(|| format!("fitting the SVR on {}", data.data.display()))?;
            for w in bad.warnings(10) {
                eprintln!("{w}");
            }
            let s = &model.selection;
            outln!(
                "{} boxes of {} in {} frames ({} skipped as bad); {} of them held out to choose \
                 C, gamma and epsilon",
                s.samples,
                model.classes.join(", "),
                dataset.frames().len() - bad.len(),
                bad.len(),
                s.held_out_samples
            );
            outln!("\n| C | gamma | epsilon | held-out AbsRel |\n|---|---|---|---|");
            for p in &s.grid {
                let chosen = if p.params == model.params {
                    " (chosen)"
                } else {
                    ""
                };
                outln!(
                    "| {} | {} | {} | {:.4}{chosen} |",
                    p.params.c,
                    p.params.gamma,
                    p.params.epsilon,
                    p.held_out_abs_rel
                );
            }
            outln!(
                "\nfitted on {} boxes (at most {MAX_FIT_SAMPLES}): {} support vectors",
                s.fit_samples,
                model.support_vectors.len()
            );
            write_atomic(&out, model.to_json()?.as_bytes())
                .with_context(|| format!("writing {}", out.display()))?;
            outln!("wrote {}", out.display());
            Ok(())
        }
    }
}
