//! Kernel microbenchmarks (divan): GEMM at darknet19's im2col shapes and every distinct conv
//! layer of darknet19 + head at 416x128, forward and backward, on 2 threads. Throughput is
//! reported in FLOPs (divan prints it as an item rate: read "items" as FLOPs).
//! `anchordist bench kernels` prints the same table with the FMA peak measured in the same run.

use anchordist::network::{DetectorShape, Network, NetworkSpec};
use anchordist::Threads;
use anchordist_kernels::conv;
use anchordist_kernels::gemm::{self, MatView};
use anchordist_kernels::im2col::ConvGeometry;
use divan::counter::ItemsCount;
use divan::Bencher;

fn main() {
    divan::main();
}

/// The distinct (geometry, filters) of the full-width network at 416x128.
fn layers() -> Vec<(ConvGeometry, usize)> {
    let net = Network::new(NetworkSpec::detector(&DetectorShape::published()), 0).unwrap();
    let mut out: Vec<(ConvGeometry, usize)> = Vec::new();
    for (_, g, f) in net.conv_geometries([1, 3, 128, 416]).unwrap() {
        if !out.contains(&(g, f)) {
            out.push((g, f));
        }
    }
    out
}

const LAYERS: [usize; 12] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11];

fn values(len: usize) -> Vec<f32> {
    (0..len)
        .map(|i| ((i * 7919) % 2001) as f32 / 1000.0 - 1.0)
        .collect()
}

#[divan::bench(args = LAYERS)]
fn gemm_alone(bencher: Bencher, layer: usize) {
    let (g, m) = layers()[layer];
    let (k, n) = (g.col_rows(), g.col_cols());
    let (w, col, mut y) = (values(m * k), values(k * n), vec![0.0; m * n]);
    let threads = Threads::new(Some(2)).unwrap();
    let par = threads.par();
    bencher
        .counter(ItemsCount::new(gemm::flops(m, n, k) as u64))
        .bench_local(|| {
            threads.install(|| {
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
}

#[divan::bench(args = LAYERS)]
fn conv_forward(bencher: Bencher, layer: usize) {
    let (g, m) = layers()[layer];
    let (x, w, mut y) = (
        values(g.input_len()),
        values(m * g.col_rows()),
        vec![0.0; m * g.col_cols()],
    );
    let mut workspace = vec![0.0; conv::workspace_len(&g, 1, m)];
    let threads = Threads::new(Some(2)).unwrap();
    let par = threads.par();
    bencher
        .counter(ItemsCount::new(conv::forward_flops(&g, 1, m) as u64))
        .bench_local(|| {
            threads.install(|| conv::forward(par, &g, 1, m, &x, &w, None, &mut y, &mut workspace))
        });
}

#[divan::bench(args = LAYERS)]
fn conv_backward(bencher: Bencher, layer: usize) {
    let (g, m) = layers()[layer];
    let (x, w, dy) = (
        values(g.input_len()),
        values(m * g.col_rows()),
        values(m * g.col_cols()),
    );
    let (mut dx, mut dw) = (vec![0.0; x.len()], vec![0.0; w.len()]);
    let mut workspace = vec![0.0; conv::backward_workspace_len(&g, 1, m)];
    let threads = Threads::new(Some(2)).unwrap();
    let par = threads.par();
    bencher
        .counter(ItemsCount::new(2 * conv::forward_flops(&g, 1, m) as u64))
        .bench_local(|| {
            threads.install(|| {
                conv::backward(
                    par,
                    &g,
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
}
