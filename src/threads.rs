//! The one thread setting of the engine.
//!
//! Every parallel section (faer's GEMM and the kernels' own loops) runs inside one rayon pool of
//! exactly `count` threads that this value owns, so a library user's global pool is never
//! touched. With one thread no pool exists and every kernel takes its sequential path.

use std::sync::Arc;

/// The most threads one setting may hold (the C ABI's `AD_MAX_THREADS` too): beyond any
/// machine the engine runs on, and few enough that a typo cannot exhaust the process's threads.
pub const MAX_THREADS: usize = 256;

/// Why a thread setting could not be made.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ThreadsError {
    /// More threads than [`MAX_THREADS`] were asked for.
    #[error("{0} threads: at most {MAX_THREADS}")]
    TooMany(usize),
    /// The operating system refused to start the worker threads.
    #[error("starting {count} worker threads: {message}")]
    Spawn {
        /// The threads asked for.
        count: usize,
        /// What the thread pool reported.
        message: String,
    },
    /// The workers' per-thread buffers would not fit the process's address space.
    #[error(
        "{count} worker threads: their per-thread buffers need {}, more than the process can allocate",
        crate::network::memory::format_bytes(*bytes)
    )]
    Memory {
        /// The threads asked for.
        count: usize,
        /// The bytes the workers not yet started on need.
        bytes: u64,
    },
}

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
    /// `Some(n)` threads (0 or 1: single-threaded), or `None` for all available cores (at
    /// most [`MAX_THREADS`]); an error when more than [`MAX_THREADS`] are asked for or the
    /// threads cannot be started.
    pub fn new(requested: Option<usize>) -> Result<Self, ThreadsError> {
        let count = match requested {
            Some(n) if n > MAX_THREADS => return Err(ThreadsError::TooMany(n)),
            Some(n) => n.max(1),
            None => std::thread::available_parallelism()
                .map_or(1, |n| n.get())
                .min(MAX_THREADS),
        };
        if count == 1 {
            return Ok(Self::single());
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(count)
            .thread_name(|i| format!("anchordist-{i}"))
            .build()
            .map_err(|e| ThreadsError::Spawn {
                count,
                message: e.to_string(),
            })?;
        // Every worker's per-thread GEMM buffer now, not on a later frame. faer makes it
        // infallibly (sized by the cache, tens of MiB), so that many workers under an
        // address-space limit would abort: one worker makes its buffers first, and the others'
        // are reserved fallibly at its cost before they make theirs.
        // Every worker started first, so that only the warm-up's buffers are measured.
        pool.broadcast(|_| ());
        let before = address_space_bytes();
        pool.install(anchordist_kernels::gemm::warm_up_thread);
        if let (Some(before), Some(after)) = (before, address_space_bytes()) {
            let bytes = after
                .saturating_sub(before)
                .saturating_mul(count as u64 - 1);
            let mut probe: Vec<u8> = Vec::new();
            if probe
                .try_reserve_exact(usize::try_from(bytes).unwrap_or(usize::MAX))
                .is_err()
            {
                return Err(ThreadsError::Memory { count, bytes });
            }
        }
        pool.broadcast(|_| anchordist_kernels::gemm::warm_up_thread());
        Ok(Self {
            count,
            pool: Some(Arc::new(pool)),
        })
    }

    /// A single-threaded setting: no pool, no threads beyond the caller's.
    pub fn single() -> Self {
        Self {
            count: 1,
            pool: None,
        }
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

/// The process's mapped address space in bytes (`VmSize`), where the system says it.
fn address_space_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmSize:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn more_threads_than_the_limit_are_an_error_and_zero_is_one() {
        let e = Threads::new(Some(MAX_THREADS + 1)).unwrap_err();
        assert_eq!(e.to_string(), "257 threads: at most 256");
        assert_eq!(Threads::new(Some(0)).unwrap().count(), 1);
        assert_eq!(Threads::new(Some(2)).unwrap().count(), 2);
        assert!(Threads::new(None).unwrap().count() <= MAX_THREADS);
    }
}
