//! Steady-state inference allocates nothing: every buffer is planned on the first pass of an
//! input shape and reused.

use anchordist::layers::Mode;
use anchordist::network::{DetectorShape, Network, NetworkSpec};
use anchordist::tensor::Tensor;
use anchordist::Threads;

#[path = "support/counting_allocator.rs"]
mod counting_allocator;
use counting_allocator::allocations;

#[test]
fn steady_state_inference_allocates_nothing() {
    let shape = DetectorShape {
        width_multiplier: 0.25,
        passthrough: true,
        ..DetectorShape::published()
    };
    for count in [1, 2] {
        let threads = Threads::new(Some(count)).unwrap();
        let mut net = Network::new(NetworkSpec::detector(&shape), 1).unwrap();
        let x = Tensor::from_vec(
            [1, 3, 128, 416],
            (0..3 * 128 * 416).map(|i| (i % 7) as f32 / 7.0).collect(),
        )
        .unwrap();
        net.forward(&threads, &x, Mode::Inference).unwrap();
        let before = allocations();
        for _ in 0..3 {
            net.forward(&threads, &x, Mode::Inference).unwrap();
        }
        let during = allocations() - before;
        assert_eq!(
            during, 0,
            "{count} threads: {during} allocations in 3 steady-state forwards"
        );
    }
}
