//! Steady-state inference allocates nothing: every buffer is planned on the first pass of an
//! input shape and reused.

use anchordist::layers::Mode;
use anchordist::network::{DetectorShape, Network, NetworkSpec};
use anchordist::tensor::Tensor;
use anchordist::Threads;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn steady_state_inference_allocates_nothing() {
    let shape = DetectorShape {
        width_multiplier: 0.25,
        passthrough: true,
        ..DetectorShape::published()
    };
    for count in [1, 2] {
        let threads = Threads::new(Some(count));
        let mut net = Network::new(NetworkSpec::detector(&shape), 1).unwrap();
        let x = Tensor::from_vec(
            [1, 3, 128, 416],
            (0..3 * 128 * 416).map(|i| (i % 7) as f32 / 7.0).collect(),
        )
        .unwrap();
        net.forward(&threads, &x, Mode::Inference).unwrap();
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        for _ in 0..3 {
            net.forward(&threads, &x, Mode::Inference).unwrap();
        }
        let during = ALLOCATIONS.load(Ordering::Relaxed) - before;
        assert_eq!(
            during, 0,
            "{count} threads: {during} allocations in 3 steady-state forwards"
        );
    }
}
