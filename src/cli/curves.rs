//! `anchordist curves`: redraws a run's `curves.png` from its `metrics.jsonl` (training
//! redraws it at every validation; this is for a log copied elsewhere or a run in progress).

use std::path::PathBuf;

use anyhow::Context;

/// Arguments of `anchordist curves`.
#[derive(clap::Args)]
pub struct Args {
    /// The run folder (holding metrics.jsonl), or a metrics.jsonl itself.
    run: PathBuf,
    /// Where to write the PNG (default: curves.png beside the log).
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let log = if args.run.is_dir() {
        args.run.join("metrics.jsonl")
    } else {
        args.run.clone()
    };
    let text =
        std::fs::read_to_string(&log).with_context(|| format!("reading {}", log.display()))?;
    let out = args.out.unwrap_or_else(|| log.with_file_name("curves.png"));
    anchordist::paths::check_output(("--out", &out), &[("the log", &log)], &[])?;
    super::save_png(&anchordist::train::curves::training_curves(&text), &out)?;
    outln!("wrote {}", out.display());
    Ok(())
}
