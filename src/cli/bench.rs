//! `anchordist bench`: kernel microbenchmarks against the machine's measured FMA peak.

use anchordist::Threads;

/// Arguments of `anchordist bench`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand)]
enum What {
    /// GEMM at darknet19's im2col shapes and every distinct conv layer, against the FMA peak.
    Kernels,
}

pub fn run(args: Args, threads: &Threads) -> anyhow::Result<()> {
    match args.what {
        What::Kernels => {
            let (isa, peak) = kernels::peak::fma_peak_gflops(threads.count());
            println!(
                "fp32 FMA peak ({}, {} threads): {peak:.0} GFLOP/s",
                isa.name(),
                threads.count()
            );
            Ok(())
        }
    }
}
