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
    /// x86-64 AVX2 with FMA and F16C (every AVX2 CPU has the latter): 8 lanes of f32.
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
                && std::arch::is_x86_feature_detected!("f16c")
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
    /// Vector registers of the instruction set: how many accumulators a micro-kernel may
    /// keep before the compiler spills them.
    const REGISTERS: usize;
    /// All lanes zero.
    fn zero(self) -> Self::V;
    /// All lanes `x`.
    fn splat(self, x: f32) -> Self::V;
    /// `a * b + c`, fused where the instruction set has it.
    fn mul_add(self, a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    /// `a + b`.
    fn add(self, a: Self::V, b: Self::V) -> Self::V;
    /// The sum of the lanes (in an order of the implementation's).
    fn sum(self, v: Self::V) -> f32;
    /// Leaky ReLU: `max(v, slope v)`, which is `v` above zero and `slope v` below for a
    /// slope under 1.
    fn leaky(self, v: Self::V, slope: f32) -> Self::V;
    /// Loads `LANES` values.
    ///
    /// # Safety
    /// `p` is valid for reading `LANES` floats.
    unsafe fn load(self, p: *const f32) -> Self::V;
    /// Loads the first `n <= LANES` lanes, the rest zero.
    ///
    /// # Safety
    /// `p` is valid for reading `n` floats.
    unsafe fn load_first(self, p: *const f32, n: usize) -> Self::V;
    /// Stores the first `n <= LANES` lanes.
    ///
    /// # Safety
    /// `p` is valid for writing `n` floats.
    unsafe fn store_first(self, p: *mut f32, v: Self::V, n: usize);
    /// Loads `LANES` IEEE half-precision values (their bits), widened to f32 exactly.
    ///
    /// # Safety
    /// `p` is valid for reading `LANES` values.
    unsafe fn load_half(self, p: *const u16) -> Self::V;
    /// Stores the `LANES` values in half precision, rounded to nearest even (beyond f16's
    /// range to infinity).
    ///
    /// # Safety
    /// `p` is valid for writing `LANES` values.
    unsafe fn store_half(self, p: *mut u16, v: Self::V);
    /// Hints that the cache line at `p` will be read soon; never faults.
    fn prefetch(self, p: *const f32);
    /// Hints that the cache line at `p` will be read later, into the second-level cache
    /// rather than the first (for data streamed from memory well ahead); never faults.
    fn prefetch_l2(self, p: *const f32);
}

/// The f32 of the IEEE half-precision value `bits`, exactly (as x86's F16C widens it).
pub fn f16_to_f32(bits: u16) -> f32 {
    let sign = u32::from(bits & 0x8000) << 16;
    let exponent = u32::from((bits >> 10) & 0x1f);
    let mantissa = u32::from(bits & 0x3ff);
    match exponent {
        // Zero and the subnormals: mantissa x 2^-24, exact in f32.
        0 => f32::from_bits(sign | (mantissa as f32 * 2f32.powi(-24)).to_bits()),
        // Infinities, and NaNs quieted with their payload kept (as x86's `vcvtph2ps`).
        31 if mantissa == 0 => f32::from_bits(sign | 0x7f80_0000),
        31 => f32::from_bits(sign | 0x7fc0_0000 | (mantissa << 13)),
        _ => f32::from_bits(sign | ((exponent + 127 - 15) << 23) | (mantissa << 13)),
    }
}

/// The IEEE half-precision bits of `x`, rounded to nearest even; beyond f16's range
/// infinity, and a NaN a quiet NaN (as x86's `vcvtps2ph` rounds).
pub fn f32_to_f16(x: f32) -> u16 {
    let bits = x.to_bits();
    let sign = ((bits >> 16) & 0x8000) as u16;
    let magnitude = bits & 0x7fff_ffff;
    if magnitude > 0x7f80_0000 {
        return sign | 0x7e00 | ((magnitude >> 13) & 0x3ff) as u16;
    }
    // From 65520, halfway between f16's largest finite value and the next power of two,
    // up: infinity (the tie rounds to the even infinity).
    if magnitude >= 0x477f_f000 {
        return sign | 0x7c00;
    }
    // Below 2^-14: a subnormal (or zero) in units of 2^-24; 1024 units round up to the
    // smallest normal, whose bits are the same number.
    if magnitude < 0x3880_0000 {
        let units = (f32::from_bits(magnitude) * 2f32.powi(24)).round_ties_even();
        return sign | units as u16;
    }
    let exponent = (magnitude >> 23) - 127 + 15;
    let mantissa = magnitude & 0x7f_ffff;
    let mut half = (exponent << 10) | (mantissa >> 13);
    let rest = mantissa & 0x1fff;
    // A carry out of the mantissa raises the exponent, as it should.
    if rest > 0x1000 || (rest == 0x1000 && half & 1 == 1) {
        half += 1;
    }
    sign | half as u16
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
    const REGISTERS: usize = 16;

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
    fn sum(self, v: Self::V) -> f32 {
        v.iter().sum()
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
    unsafe fn load_half(self, p: *const u16) -> Self::V {
        // SAFETY: as the caller promises.
        let bits = unsafe { p.cast::<[u16; PORTABLE_LANES]>().read_unaligned() };
        bits.map(f16_to_f32)
    }
    #[inline(always)]
    unsafe fn store_half(self, p: *mut u16, v: Self::V) {
        // SAFETY: as the caller promises.
        unsafe {
            p.cast::<[u16; PORTABLE_LANES]>()
                .write_unaligned(v.map(f32_to_f16))
        }
    }
    #[inline(always)]
    fn prefetch(self, _p: *const f32) {}
    #[inline(always)]
    fn prefetch_l2(self, _p: *const f32) {}
}

#[cfg(target_arch = "x86_64")]
pub use x86::{Avx2, Avx512};

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::Simd;
    use std::arch::x86_64::*;

    /// AVX2 with FMA and F16C: 8 lanes.
    #[derive(Debug, Clone, Copy)]
    pub struct Avx2(());

    impl Avx2 {
        /// The token, where this CPU has AVX2, FMA and F16C.
        pub fn new() -> Option<Self> {
            (std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
                && std::arch::is_x86_feature_detected!("f16c"))
            .then_some(Self(()))
        }

        /// The token without checking.
        ///
        /// # Safety
        /// The CPU has AVX2, FMA and F16C.
        #[inline(always)]
        pub unsafe fn new_unchecked() -> Self {
            Self(())
        }
    }

    /// AVX-512F: 16 lanes.
    #[derive(Debug, Clone, Copy)]
    pub struct Avx512(());

    impl Avx512 {
        /// The token, where this CPU has AVX-512F.
        pub fn new() -> Option<Self> {
            std::arch::is_x86_feature_detected!("avx512f").then_some(Self(()))
        }

        /// The token without checking.
        ///
        /// # Safety
        /// The CPU has AVX-512F.
        #[inline(always)]
        pub unsafe fn new_unchecked() -> Self {
            Self(())
        }
    }

    /// The mask that keeps the first `n` of 16 lanes.
    #[inline(always)]
    fn first_of_16(n: usize) -> __mmask16 {
        ((1u32 << n.min(16)) - 1) as __mmask16
    }

    // SAFETY (every method): a value of `Avx512` exists only where the CPU has AVX-512F.
    impl Simd for Avx512 {
        type V = __m512;
        const LANES: usize = 16;
        const REGISTERS: usize = 32;

        #[inline(always)]
        fn zero(self) -> __m512 {
            unsafe { _mm512_setzero_ps() }
        }
        #[inline(always)]
        fn splat(self, x: f32) -> __m512 {
            unsafe { _mm512_set1_ps(x) }
        }
        #[inline(always)]
        fn mul_add(self, a: __m512, b: __m512, c: __m512) -> __m512 {
            unsafe { _mm512_fmadd_ps(a, b, c) }
        }
        #[inline(always)]
        fn add(self, a: __m512, b: __m512) -> __m512 {
            unsafe { _mm512_add_ps(a, b) }
        }
        #[inline(always)]
        fn sum(self, v: __m512) -> f32 {
            unsafe { _mm512_reduce_add_ps(v) }
        }
        #[inline(always)]
        fn leaky(self, v: __m512, slope: f32) -> __m512 {
            unsafe { _mm512_max_ps(v, _mm512_mul_ps(v, _mm512_set1_ps(slope))) }
        }
        #[inline(always)]
        unsafe fn load(self, p: *const f32) -> __m512 {
            unsafe { _mm512_loadu_ps(p) }
        }
        #[inline(always)]
        unsafe fn load_first(self, p: *const f32, n: usize) -> __m512 {
            // Masked-off lanes are not read, so they cannot fault.
            unsafe { _mm512_maskz_loadu_ps(first_of_16(n), p) }
        }
        #[inline(always)]
        unsafe fn store_first(self, p: *mut f32, v: __m512, n: usize) {
            unsafe { _mm512_mask_storeu_ps(p, first_of_16(n), v) }
        }
        #[inline(always)]
        unsafe fn load_half(self, p: *const u16) -> __m512 {
            unsafe { _mm512_cvtph_ps(_mm256_loadu_si256(p.cast())) }
        }
        #[inline(always)]
        unsafe fn store_half(self, p: *mut u16, v: __m512) {
            unsafe {
                let half = _mm512_cvtps_ph::<_MM_FROUND_TO_NEAREST_INT>(v);
                _mm256_storeu_si256(p.cast(), half)
            }
        }
        #[inline(always)]
        fn prefetch(self, p: *const f32) {
            unsafe { _mm_prefetch::<_MM_HINT_T0>(p.cast()) }
        }
        #[inline(always)]
        fn prefetch_l2(self, p: *const f32) {
            unsafe { _mm_prefetch::<_MM_HINT_T1>(p.cast()) }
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

    // SAFETY (every method): a value of `Avx2` exists only where the CPU has AVX2, FMA and
    // F16C.
    impl Simd for Avx2 {
        type V = __m256;
        const LANES: usize = 8;
        const REGISTERS: usize = 16;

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
        fn sum(self, v: __m256) -> f32 {
            unsafe {
                let quad = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
                let pair = _mm_add_ps(quad, _mm_movehl_ps(quad, quad));
                _mm_cvtss_f32(_mm_add_ss(pair, _mm_movehdup_ps(pair)))
            }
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
        unsafe fn load_half(self, p: *const u16) -> __m256 {
            unsafe { _mm256_cvtph_ps(_mm_loadu_si128(p.cast())) }
        }
        #[inline(always)]
        unsafe fn store_half(self, p: *mut u16, v: __m256) {
            unsafe {
                let half = _mm256_cvtps_ph::<_MM_FROUND_TO_NEAREST_INT>(v);
                _mm_storeu_si128(p.cast(), half)
            }
        }
        #[inline(always)]
        fn prefetch(self, p: *const f32) {
            unsafe { _mm_prefetch::<_MM_HINT_T0>(p.cast()) }
        }
        #[inline(always)]
        fn prefetch_l2(self, p: *const f32) {
            unsafe { _mm_prefetch::<_MM_HINT_T1>(p.cast()) }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every operation of an implementation against the same operation lane by lane in plain
    /// f32 arithmetic (what [`Portable`] does), and its half-precision conversions against
    /// [`f16_to_f32`] and [`f32_to_f16`].
    fn agrees_with_plain_arithmetic<S: Simd>(s: S) {
        let lanes = S::LANES;
        let a: Vec<f32> = (0..lanes).map(|i| i as f32 - 3.5).collect();
        let b: Vec<f32> = (0..lanes).map(|i| 0.25 * i as f32 + 1.0).collect();
        let read = |v: S::V| {
            let mut out = vec![f32::NAN; lanes];
            // SAFETY: `out` holds LANES floats.
            unsafe { s.store_first(out.as_mut_ptr(), v, lanes) };
            out
        };
        let lane_wise = |f: &dyn Fn(f32, f32) -> f32| -> Vec<f32> {
            a.iter().zip(&b).map(|(&x, &y)| f(x, y)).collect()
        };
        // SAFETY: a and b hold LANES floats.
        let (va, vb) = unsafe { (s.load(a.as_ptr()), s.load(b.as_ptr())) };
        assert_eq!(read(s.zero()), vec![0.0; lanes]);
        assert_eq!(read(s.splat(2.5)), vec![2.5; lanes]);
        assert_eq!(read(s.add(va, vb)), lane_wise(&|x, y| x + y));
        // Fused or not, these products and sums are exact in f32.
        assert_eq!(read(s.mul_add(va, vb, vb)), lane_wise(&|x, y| x * y + y));
        assert_eq!(read(s.leaky(va, 0.1)), lane_wise(&|x, _| x.max(0.1 * x)));
        // Small integers and quarters: exact in any order.
        assert_eq!(s.sum(vb), b.iter().sum::<f32>());
        for n in 0..lanes {
            // SAFETY: `a` holds LANES >= n floats.
            let first = read(unsafe { s.load_first(a.as_ptr(), n) });
            let want: Vec<f32> = (0..lanes).map(|i| if i < n { a[i] } else { 0.0 }).collect();
            assert_eq!(first, want, "load_first {n}");
            let mut out = vec![-1.0; lanes];
            // SAFETY: `out` holds LANES >= n floats.
            unsafe { s.store_first(out.as_mut_ptr(), va, n) };
            let want: Vec<f32> = (0..lanes)
                .map(|i| if i < n { a[i] } else { -1.0 })
                .collect();
            assert_eq!(out, want, "store_first {n}");
        }
        // Every half-precision value widened, NaNs compared by their bits.
        let all: Vec<u16> = (0..=u16::MAX).collect();
        for chunk in all.chunks_exact(lanes) {
            // SAFETY: the chunk holds LANES values.
            let wide = read(unsafe { s.load_half(chunk.as_ptr()) });
            for (&h, &w) in chunk.iter().zip(&wide) {
                assert_eq!(w.to_bits(), f16_to_f32(h).to_bits(), "{h:#06x}");
            }
        }
        // f32 values around every rounding case narrowed: ties, the range's ends, the
        // subnormals, infinities; and a spread of ordinary values.
        let mut values: Vec<f32> = vec![
            0.0,
            -0.0,
            1.0,
            65504.0,
            65519.99,
            65520.0,
            65536.0,
            1e9,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MIN_POSITIVE,
            2f32.powi(-24),
            2f32.powi(-25),
            3.0 * 2f32.powi(-25),
            2f32.powi(-14),
            2f32.powi(-14) - 2f32.powi(-25),
            1.0 + 2f32.powi(-11),
            1.0 + 3.0 * 2f32.powi(-11),
            1.0 + 2f32.powi(-11) + 2f32.powi(-20),
        ];
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        while !values.len().is_multiple_of(lanes) || values.len() < 4096 {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let bits = (state >> 32) as u32;
            // Exponents within and around f16's range.
            let exponent = 100 + (bits >> 24) % 50;
            values.push(f32::from_bits((bits & 0x807f_ffff) | (exponent << 23)));
        }
        for chunk in values.chunks_exact(lanes) {
            let mut half = vec![0u16; lanes];
            // SAFETY: the chunk and `half` hold LANES values.
            unsafe { s.store_half(half.as_mut_ptr(), s.load(chunk.as_ptr())) };
            for (&x, &h) in chunk.iter().zip(&half) {
                assert_eq!(h, f32_to_f16(x), "{x:e}");
            }
        }
    }

    #[test]
    fn implementations_agree_with_plain_arithmetic() {
        agrees_with_plain_arithmetic(Portable);
        #[cfg(target_arch = "x86_64")]
        {
            match Avx2::new() {
                Some(avx2) => agrees_with_plain_arithmetic(avx2),
                None => {
                    eprintln!("not run: the AVX2 implementation (this CPU lacks AVX2, FMA or F16C)")
                }
            }
            match Avx512::new() {
                Some(avx512) => agrees_with_plain_arithmetic(avx512),
                None => eprintln!("not run: the AVX-512 implementation (this CPU lacks AVX-512F)"),
            }
        }
    }

    #[test]
    fn half_precision_conversions_round_to_nearest_even() {
        for (x, h) in [
            (1.0f32, 0x3c00u16),
            (-2.0, 0xc000),
            (65504.0, 0x7bff),
            (65519.0, 0x7bff),
            (65520.0, 0x7c00),
            (2f32.powi(-24), 0x0001),
            (2f32.powi(-25), 0x0000),
            (3.0 * 2f32.powi(-25), 0x0002),
            (2f32.powi(-14), 0x0400),
            (2f32.powi(-14) - 2f32.powi(-25), 0x0400),
            (1.0 + 2f32.powi(-11), 0x3c00),
            (1.0 + 3.0 * 2f32.powi(-11), 0x3c02),
            (f32::INFINITY, 0x7c00),
            (-0.0, 0x8000),
        ] {
            assert_eq!(f32_to_f16(x), h, "{x:e}");
        }
        assert!(f16_to_f32(f32_to_f16(f32::NAN)).is_nan());
        // Every finite half value survives the round trip.
        for h in (0..=u16::MAX).filter(|h| h & 0x7c00 != 0x7c00) {
            assert_eq!(f32_to_f16(f16_to_f32(h)), h, "{h:#06x}");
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
