//! The one thread setting of the engine.
//!
//! Every parallel section (faer's GEMM and the kernels' own loops) runs inside one rayon pool of
//! exactly `count` threads that this value owns, so a library user's global pool is never
//! touched. With one thread no pool exists and every kernel takes its sequential path.

use std::sync::Arc;

/// How many threads the engine may use, and the pool that holds them.
#[derive(Clone)]
pub struct Threads {
    count: usize,
    pool: Option<Arc<rayon::ThreadPool>>,
}

impl std::fmt::Debug for Threads {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Threads")
            .field("count", &self.count)
            .finish()
    }
}

impl Threads {
    /// `Some(n)` threads (0 or 1: single-threaded), or `None` for all available cores.
    pub fn new(requested: Option<usize>) -> Self {
        let count = requested
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
            .max(1);
        let pool = (count > 1).then(|| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(count)
                .thread_name(|i| format!("anchordist-{i}"))
                .build()
                .expect("spawning worker threads");
            // Every worker's per-thread GEMM buffer now, not on a later frame.
            pool.broadcast(|_| kernels::gemm::warm_up_thread());
            Arc::new(pool)
        });
        Self { count, pool }
    }

    /// A single-threaded setting: no pool, no threads beyond the caller's.
    pub fn single() -> Self {
        Self::new(Some(1))
    }

    /// The number of threads.
    pub fn count(&self) -> usize {
        self.count
    }

    /// The parallelism to hand to kernels: `Par::Seq` for one thread.
    pub fn par(&self) -> faer::Par {
        if self.count == 1 {
            faer::Par::Seq
        } else {
            faer::Par::rayon(self.count)
        }
    }

    /// Runs `work` inside this setting's pool (directly on the caller's thread when single).
    pub fn install<R: Send>(&self, work: impl FnOnce() -> R + Send) -> R {
        match &self.pool {
            Some(pool) => pool.install(work),
            None => work(),
        }
    }
}
