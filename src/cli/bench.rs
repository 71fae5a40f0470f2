//! `anchordist bench`: kernel microbenchmarks against the machine's FMA peak, measured in the
//! same run.

use anchordist::network::{DetectorShape, Network, NetworkSpec};
use anchordist::Threads;
use kernels::conv;
use kernels::gemm::{self, MatView};
use kernels::im2col::ConvGeometry;
use std::time::{Duration, Instant};

/// Arguments of `anchordist bench`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand)]
enum What {
    /// GEMM at darknet19's im2col shapes and every distinct conv layer of darknet19 + head,
    /// forward and backward, against the fp32 FMA peak measured in the same run.
    Kernels(KernelArgs),
}

#[derive(clap::Args)]
struct KernelArgs {
    /// Input width of the network whose layers are timed.
    #[arg(long, default_value_t = 416)]
    width: usize,
    /// Input height.
    #[arg(long, default_value_t = 128)]
    height: usize,
    /// Width multiplier of the network.
    #[arg(long, default_value_t = 1.0)]
    mult: f32,
    /// Seconds spent timing each row (at least 3 repetitions).
    #[arg(long, default_value_t = 0.3)]
    seconds: f64,
}

pub fn run(args: Args, threads: &Threads) -> anyhow::Result<()> {
    match args.what {
        What::Kernels(k) => kernels_table(&k, threads),
    }
}

/// Median time of `work`, after one warm-up call, over at least 3 calls and `seconds`.
fn median_time(seconds: f64, mut work: impl FnMut()) -> Duration {
    work();
    let mut times = Vec::new();
    let start = Instant::now();
    while times.len() < 3 || (start.elapsed().as_secs_f64() < seconds && times.len() < 1000) {
        let t = Instant::now();
        work();
        times.push(t.elapsed());
    }
    times.sort();
    times[times.len() / 2]
}

fn pseudo_random(len: usize, seed: u32) -> Vec<f32> {
    (0..len as u32)
        .map(|i| ((i.wrapping_mul(2_654_435_761) ^ seed) % 2001) as f32 / 1000.0 - 1.0)
        .collect()
}

fn kernels_table(args: &KernelArgs, threads: &Threads) -> anyhow::Result<()> {
    let (isa, peak) = kernels::peak::fma_peak_gflops(threads.count());
    println!(
        "fp32 FMA peak ({}, {} thread{}): {peak:.0} GFLOP/s, measured now",
        isa.name(),
        threads.count(),
        if threads.count() == 1 { "" } else { "s" }
    );
    let shape = DetectorShape {
        width_multiplier: args.mult,
        ..DetectorShape::published()
    };
    let net = Network::new(NetworkSpec::detector(&shape), 0)?;
    let input = [1, 3, args.height, args.width];
    let mut layers: Vec<(String, ConvGeometry, usize)> = Vec::new();
    for (i, g, filters) in net.conv_geometries(input)? {
        if !layers.iter().any(|(_, lg, lf)| *lg == g && *lf == filters) {
            layers.push((format!("L{i}"), g, filters));
        }
    }
    println!(
        "darknet19 + head at {}x{}, mult {}, batch 1: {} distinct conv layers",
        args.width,
        args.height,
        args.mult,
        layers.len()
    );
    println!();
    println!(
        "| layer | conv | M | K | N | GEMM GFLOP/s | % peak | fwd GFLOP/s | fwd / GEMM | bwd GFLOP/s | % peak |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let par = threads.par();
    let mut totals = [0.0f64; 3];
    for (name, g, filters) in &layers {
        let (m, k, n) = (*filters, g.col_rows(), g.col_cols());
        let x = pseudo_random(g.input_len(), 1);
        let w = pseudo_random(m * k, 2);
        let col = pseudo_random(k * n, 3);
        let dy = pseudo_random(m * n, 4);
        let mut y = vec![0.0; m * n];
        let mut workspace = vec![0.0; conv::workspace_len(g)];
        let flops = gemm::flops(m, n, k);
        let t_gemm = threads.install(|| {
            median_time(args.seconds, || {
                gemm::gemm(
                    par,
                    MatView::dense(&w, m, k),
                    MatView::dense(&col, k, n),
                    &mut y,
                    n,
                    false,
                )
            })
        });
        let t_fwd = threads.install(|| {
            median_time(args.seconds, || {
                conv::forward(par, g, 1, m, &x, &w, None, &mut y, &mut workspace)
            })
        });
        let (mut dx, mut dw) = (vec![0.0; x.len()], vec![0.0; w.len()]);
        let t_bwd = threads.install(|| {
            median_time(args.seconds, || {
                conv::backward(
                    par,
                    g,
                    1,
                    m,
                    &x,
                    &w,
                    &dy,
                    Some(&mut dx),
                    &mut dw,
                    None,
                    &mut workspace,
                )
            })
        });
        totals[0] += t_gemm.as_secs_f64();
        totals[1] += t_fwd.as_secs_f64();
        totals[2] += t_bwd.as_secs_f64();
        let rate = |t: Duration, f: f64| f / t.as_secs_f64() / 1e9;
        println!(
            "| {name} | {0}x{0}/{1} {2}->{m} @{3}x{4} | {m} | {k} | {n} | {5:.0} | {6:.0}% | {7:.0} | {8:.2} | {9:.0} | {10:.0}% |",
            g.kernel,
            g.stride,
            g.channels,
            g.width,
            g.height,
            rate(t_gemm, flops),
            100.0 * rate(t_gemm, flops) / peak,
            rate(t_fwd, flops),
            t_fwd.as_secs_f64() / t_gemm.as_secs_f64(),
            rate(t_bwd, 2.0 * flops),
            100.0 * rate(t_bwd, 2.0 * flops) / peak,
        );
    }
    println!();
    println!(
        "sum over distinct layers: GEMM {:.1} ms, conv forward {:.1} ms ({:.2}x), conv backward {:.1} ms",
        totals[0] * 1e3,
        totals[1] * 1e3,
        totals[1] / totals[0],
        totals[2] * 1e3
    );
    Ok(())
}
