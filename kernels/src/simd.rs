//! The SIMD levels the kernels have paths for, which one this process uses, and [`Simd`]: the
//! vector operations the portable micro-kernels are written over, once, with one
//! implementation per instruction set.
//!
//! The level in use is the best this CPU has ([`detected`]), capped by the environment
//! variable `ANCHORDIST_SIMD` (`scalar`, `avx2` or `avx512`) and, on the calling thread, by
//! [`with_level`] (for tests that run every path the CPU supports). Every kernel that chooses
//! a path asks [`level`] on the thread that calls it and hands the answer to the threads it
//! forks, so that one call takes one path.
//!
//! Adding an instruction set (NEON, say) takes a [`Level`] variant, its detection in
//! [`detected`], an implementation of [`Simd`] on its intrinsics and a `#[target_feature]`
//! entry point beside the AVX2 one wherever a kernel dispatches on the level.

use std::cell::Cell;
use std::sync::OnceLock;

/// A family of vector instructions the kernels have paths for, from the narrowest.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Level {
    /// Portable code: no intrinsics, whatever the compiler makes of plain loops.
    Scalar,
    /// x86-64 AVX2 with FMA: 8 lanes of f32.
    Avx2,
    /// x86-64 AVX-512F: 16 lanes of f32.
    Avx512,
}

impl Level {
    /// Every level, from the narrowest.
    pub const ALL: [Level; 3] = [Level::Scalar, Level::Avx2, Level::Avx512];

    /// The name `ANCHORDIST_SIMD` takes and reports print.
    pub fn name(self) -> &'static str {
        match self {
            Level::Scalar => "scalar",
            Level::Avx2 => "avx2",
            Level::Avx512 => "avx512",
        }
    }

    /// The level of a name as `ANCHORDIST_SIMD` spells it.
    pub fn from_name(name: &str) -> Option<Level> {
        Level::ALL.into_iter().find(|l| l.name() == name.trim())
    }
}

impl std::fmt::Display for Level {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The widest level this CPU runs.
pub fn detected() -> Level {
    static DETECTED: OnceLock<Level> = OnceLock::new();
    *DETECTED.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Level::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Level::Avx2;
            }
        }
        Level::Scalar
    })
}

/// The cap `ANCHORDIST_SIMD` sets, if it names a level. An unknown name is reported once on
/// standard error and ignored.
pub fn environment_cap() -> Option<Level> {
    static CAP: OnceLock<Option<Level>> = OnceLock::new();
    *CAP.get_or_init(|| {
        let value = std::env::var("ANCHORDIST_SIMD").ok()?;
        let level = Level::from_name(&value);
        if level.is_none() {
            eprintln!(
                "warning: ANCHORDIST_SIMD={value:?} names no SIMD level (scalar, avx2, avx512); ignored"
            );
        }
        level
    })
}

thread_local! {
    static THREAD_CAP: Cell<Option<Level>> = const { Cell::new(None) };
}

/// The level the kernels use on this thread: [`detected`], capped by `ANCHORDIST_SIMD` and by
/// [`with_level`].
pub fn level() -> Level {
    let mut level = detected();
    if let Some(cap) = environment_cap() {
        level = level.min(cap);
    }
    if let Some(cap) = THREAD_CAP.with(Cell::get) {
        level = level.min(cap);
    }
    level
}

/// Runs `f` with this thread's kernels capped at `cap` (never above what [`level`] gives
/// without it: a cap inside another keeps the lower), restoring the previous cap after.
pub fn with_level<R>(cap: Level, f: impl FnOnce() -> R) -> R {
    struct Restore(Option<Level>);
    impl Drop for Restore {
        fn drop(&mut self) {
            THREAD_CAP.with(|c| c.set(self.0));
        }
    }
    let outer = THREAD_CAP.with(Cell::get);
    let _restore = Restore(outer);
    THREAD_CAP.with(|c| c.set(Some(outer.map_or(cap, |outer| outer.min(cap)))));
    f()
}

/// The levels this process can run, from the narrowest: those up to [`detected`] and the
/// environment's cap.
pub fn runnable() -> Vec<Level> {
    let top = environment_cap().map_or(detected(), |cap| cap.min(detected()));
    Level::ALL.into_iter().filter(|&l| l <= top).collect()
}

/// Runs `check` under each level this process can run, and prints, for the test output, which
/// levels it ran and which it could not (never counted as passed: they are named as not run).
pub fn for_each_runnable_level(what: &str, mut check: impl FnMut(Level)) {
    let runnable = runnable();
    for level in Level::ALL {
        if runnable.contains(&level) {
            with_level(level, || check(level));
        } else {
            eprintln!(
                "not run: {what} at {level} (this CPU or ANCHORDIST_SIMD allows up to {})",
                runnable.last().copied().unwrap_or(Level::Scalar)
            );
        }
    }
    eprintln!(
        "ran: {what} at {}",
        runnable
            .iter()
            .map(|l| l.name())
            .collect::<Vec<_>>()
            .join(", ")
    );
}

/// Vectors of f32 and the operations the portable micro-kernels use. A value of an
/// implementing type is proof that the CPU runs its instructions: only [`Portable`] can be
/// made anywhere.
pub trait Simd: Copy {
    /// One vector.
    type V: Copy;
    /// Lanes of one vector.
    const LANES: usize;
    /// All lanes zero.
    fn zero(self) -> Self::V;
    /// All lanes `x`.
    fn splat(self, x: f32) -> Self::V;
    /// `a * b + c`, fused where the instruction set has it.
    fn mul_add(self, a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    /// `a + b`.
    fn add(self, a: Self::V, b: Self::V) -> Self::V;
    /// Leaky ReLU: `max(v, slope v)`, which is `v` above zero and `slope v` below for a
    /// slope under 1.
    fn leaky(self, v: Self::V, slope: f32) -> Self::V;
    /// Loads `LANES` values.
    ///
    /// # Safety
    /// `p` is valid for reading `LANES` floats.
    unsafe fn load(self, p: *const f32) -> Self::V;
    /// Loads the first `n < LANES` lanes, the rest zero.
    ///
    /// # Safety
    /// `p` is valid for reading `n` floats.
    unsafe fn load_first(self, p: *const f32, n: usize) -> Self::V;
    /// Stores the first `n <= LANES` lanes.
    ///
    /// # Safety
    /// `p` is valid for writing `n` floats.
    unsafe fn store_first(self, p: *mut f32, v: Self::V, n: usize);
    /// Hints that the cache line at `p` will be read soon; never faults.
    fn prefetch(self, p: *const f32);
}

/// Lanes of [`Portable`]: as many as AVX2's, so that both take the same tiles.
const PORTABLE_LANES: usize = 8;

/// Plain arrays and loops: the scalar path, and the reference every other implementation
/// of [`Simd`] must agree with.
#[derive(Debug, Clone, Copy, Default)]
pub struct Portable;

impl Simd for Portable {
    type V = [f32; PORTABLE_LANES];
    const LANES: usize = PORTABLE_LANES;

    #[inline(always)]
    fn zero(self) -> Self::V {
        [0.0; PORTABLE_LANES]
    }
    #[inline(always)]
    fn splat(self, x: f32) -> Self::V {
        [x; PORTABLE_LANES]
    }
    #[inline(always)]
    fn mul_add(self, a: Self::V, b: Self::V, c: Self::V) -> Self::V {
        std::array::from_fn(|i| a[i] * b[i] + c[i])
    }
    #[inline(always)]
    fn add(self, a: Self::V, b: Self::V) -> Self::V {
        std::array::from_fn(|i| a[i] + b[i])
    }
    #[inline(always)]
    fn leaky(self, v: Self::V, slope: f32) -> Self::V {
        v.map(|x| x.max(x * slope))
    }
    #[inline(always)]
    unsafe fn load(self, p: *const f32) -> Self::V {
        // SAFETY: as the caller promises.
        unsafe { p.cast::<Self::V>().read_unaligned() }
    }
    #[inline(always)]
    unsafe fn load_first(self, p: *const f32, n: usize) -> Self::V {
        // SAFETY: as the caller promises, lane i < n is readable.
        std::array::from_fn(|i| if i < n { unsafe { *p.add(i) } } else { 0.0 })
    }
    #[inline(always)]
    unsafe fn store_first(self, p: *mut f32, v: Self::V, n: usize) {
        for (i, &x) in v.iter().enumerate().take(n) {
            // SAFETY: as the caller promises, lane i < n is writable.
            unsafe { *p.add(i) = x };
        }
    }
    #[inline(always)]
    fn prefetch(self, _p: *const f32) {}
}

#[cfg(target_arch = "x86_64")]
pub use x86::Avx2;

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::Simd;
    use std::arch::x86_64::*;

    /// AVX2 with FMA: 8 lanes.
    #[derive(Debug, Clone, Copy)]
    pub struct Avx2(());

    impl Avx2 {
        /// The token, where this CPU has AVX2 and FMA.
        pub fn new() -> Option<Self> {
            (std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma"))
            .then_some(Self(()))
        }

        /// The token without checking.
        ///
        /// # Safety
        /// The CPU has AVX2 and FMA.
        #[inline(always)]
        pub unsafe fn new_unchecked() -> Self {
            Self(())
        }
    }

    /// The mask that keeps the first `n` of 8 lanes, for `maskload` / `maskstore`.
    #[inline(always)]
    fn first_lanes(n: usize) -> __m256i {
        const RAMP: [i32; 16] = [-1, -1, -1, -1, -1, -1, -1, -1, 0, 0, 0, 0, 0, 0, 0, 0];
        let n = n.min(8);
        // SAFETY: 8 - n + 8 <= 16 values of the ramp; the token proves AVX.
        unsafe { _mm256_loadu_si256(RAMP.as_ptr().add(8 - n).cast()) }
    }

    // SAFETY (every method): a value of `Avx2` exists only where the CPU has AVX2 and FMA.
    impl Simd for Avx2 {
        type V = __m256;
        const LANES: usize = 8;

        #[inline(always)]
        fn zero(self) -> __m256 {
            unsafe { _mm256_setzero_ps() }
        }
        #[inline(always)]
        fn splat(self, x: f32) -> __m256 {
            unsafe { _mm256_set1_ps(x) }
        }
        #[inline(always)]
        fn mul_add(self, a: __m256, b: __m256, c: __m256) -> __m256 {
            unsafe { _mm256_fmadd_ps(a, b, c) }
        }
        #[inline(always)]
        fn add(self, a: __m256, b: __m256) -> __m256 {
            unsafe { _mm256_add_ps(a, b) }
        }
        #[inline(always)]
        fn leaky(self, v: __m256, slope: f32) -> __m256 {
            unsafe { _mm256_max_ps(v, _mm256_mul_ps(v, _mm256_set1_ps(slope))) }
        }
        #[inline(always)]
        unsafe fn load(self, p: *const f32) -> __m256 {
            unsafe { _mm256_loadu_ps(p) }
        }
        #[inline(always)]
        unsafe fn load_first(self, p: *const f32, n: usize) -> __m256 {
            // Masked-off lanes are not read, so they cannot fault.
            unsafe { _mm256_maskload_ps(p, first_lanes(n)) }
        }
        #[inline(always)]
        unsafe fn store_first(self, p: *mut f32, v: __m256, n: usize) {
            if n >= 8 {
                unsafe { _mm256_storeu_ps(p, v) }
            } else {
                unsafe { _mm256_maskstore_ps(p, first_lanes(n), v) }
            }
        }
        #[inline(always)]
        fn prefetch(self, p: *const f32) {
            unsafe { _mm_prefetch::<_MM_HINT_T0>(p.cast()) }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every operation of an implementation against [`Portable`]'s, lane by lane.
    fn agrees_with_portable<S: Simd>(s: S) {
        assert_eq!(S::LANES, Portable::LANES);
        let a: Vec<f32> = (0..S::LANES).map(|i| i as f32 - 3.5).collect();
        let b: Vec<f32> = (0..S::LANES).map(|i| 0.25 * i as f32 + 1.0).collect();
        let read = |v: S::V| {
            let mut out = vec![f32::NAN; S::LANES];
            // SAFETY: `out` holds LANES floats.
            unsafe { s.store_first(out.as_mut_ptr(), v, S::LANES) };
            out
        };
        let p = Portable;
        let pv = |x: &[f32]| unsafe { p.load(x.as_ptr()) };
        // SAFETY: a and b hold LANES floats.
        let (va, vb) = unsafe { (s.load(a.as_ptr()), s.load(b.as_ptr())) };
        assert_eq!(read(s.zero()), p.zero().to_vec());
        assert_eq!(read(s.splat(2.5)), p.splat(2.5).to_vec());
        assert_eq!(read(s.add(va, vb)), p.add(pv(&a), pv(&b)).to_vec());
        // Fused or not, these products and sums are exact in f32.
        let fused = read(s.mul_add(va, vb, vb));
        assert_eq!(fused, p.mul_add(pv(&a), pv(&b), pv(&b)).to_vec());
        assert_eq!(read(s.leaky(va, 0.1)), p.leaky(pv(&a), 0.1).to_vec());
        for n in 0..S::LANES {
            // SAFETY: `a` holds LANES >= n floats.
            let first = read(unsafe { s.load_first(a.as_ptr(), n) });
            let want: Vec<f32> = (0..S::LANES)
                .map(|i| if i < n { a[i] } else { 0.0 })
                .collect();
            assert_eq!(first, want, "load_first {n}");
            let mut out = vec![-1.0; S::LANES];
            // SAFETY: `out` holds LANES >= n floats.
            unsafe { s.store_first(out.as_mut_ptr(), va, n) };
            let want: Vec<f32> = (0..S::LANES)
                .map(|i| if i < n { a[i] } else { -1.0 })
                .collect();
            assert_eq!(out, want, "store_first {n}");
        }
    }

    #[test]
    fn implementations_agree_with_the_portable_one() {
        agrees_with_portable(Portable);
        #[cfg(target_arch = "x86_64")]
        match Avx2::new() {
            Some(avx2) => agrees_with_portable(avx2),
            None => eprintln!("not run: the AVX2 implementation (this CPU lacks AVX2 or FMA)"),
        }
    }

    #[test]
    fn the_level_is_capped_on_this_thread_only() {
        let top = level();
        with_level(Level::Scalar, || {
            assert_eq!(level(), Level::Scalar);
            let other = std::thread::spawn(level).join().unwrap();
            assert_eq!(other, top, "another thread keeps its level");
            with_level(Level::Avx512, || {
                assert_eq!(level(), Level::Scalar, "a cap never raises")
            });
        });
        assert_eq!(level(), top);
        assert_eq!(Level::from_name("avx2"), Some(Level::Avx2));
        assert_eq!(Level::from_name("sse"), None);
        assert!(runnable().contains(&Level::Scalar) && runnable().contains(&top));
    }
}
