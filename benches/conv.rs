//! Kernel microbenchmarks (divan): GEMM at darknet19's im2col shapes and every distinct conv
//! layer of darknet19 + head at 416x128, forward and backward, on 2 threads. Throughput is
//! reported in FLOPs (divan prints it as an item rate: read "items" as FLOPs).
//! `anchordist bench kernels` prints the same table with the FMA peak measured in the same run.

use anchordist::bench::kernels::{distinct_layers, DistinctLayer};
use anchordist::network::{DetectorShape, Network, NetworkSpec};
use anchordist::Threads;
use anchordist_kernels::conv;
use anchordist_kernels::gemm::{self, MatView};
use divan::counter::ItemsCount;
use divan::Bencher;

fn main() {
    divan::main();
}

/// The distinct convolutions of the full-width network at 416x128.
fn layers() -> Vec<DistinctLayer> {
    let net = Network::new(NetworkSpec::detector(&DetectorShape::published()), 0).unwrap();
    distinct_layers(&net, [1, 3, 128, 416]).unwrap()
}

const LAYERS: [usize; 12] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11];

fn values(len: usize) -> Vec<f32> {
    (0..len)
        .map(|i| ((i * 7919) % 2001) as f32 / 1000.0 - 1.0)
        .collect()
}

#[divan::bench(args = LAYERS)]
fn gemm_alone(bencher: Bencher, index: usize) {
    let layer = layers()[index];
    let (g, m) = (layer.geometry, layer.filters);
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
fn conv_forward(bencher: Bencher, index: usize) {
    let layer = layers()[index];
    let (g, m) = (layer.geometry, layer.filters);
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
fn conv_backward(bencher: Bencher, index: usize) {
    let layer = layers()[index];
    let (g, m) = (layer.geometry, layer.filters);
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
                layer.backward_one_image(par, (&x, &w, &dy), (&mut dx, &mut dw), &mut workspace)
            })
        });
}
