//! Numeric kernels on slices with explicit dimensions and strides: im2col, GEMM, convolution,
//! batch normalisation, activations, pooling, reorg, concatenation, softmax.
//!
//! Every kernel that has a fast form sits beside a plain reference in a `reference` module:
//! nested loops, obviously right, generic over [`Float`] so that gradients can be checked by
//! finite differences in f64. The fast forms are f32 and are tested against the references.
//! Knows nothing of layers or models.
//!
//! Conventions: images are NCHW and contiguous; backward kernels *add* their input gradient
//! into `dx` (so that a tensor consumed twice, as by a route, gathers both contributions), while
//! forward kernels overwrite their output.
#![warn(missing_docs)]

pub mod activation;
pub mod aligned;
pub mod batch_norm;
pub mod concat;
pub mod conv;
pub mod direct;
pub mod gemm;
pub mod im2col;
pub mod narrow;
pub mod packed;
pub mod peak;
pub mod pool;
pub mod reorg;
pub mod simd;
pub mod softmax;
pub mod winograd;

/// Defines `fn $name(args)` whose body is compiled three times, for AVX-512F, for AVX2 with
/// FMA and for the baseline target, and dispatched at run time to the SIMD level in use
/// ([`simd::level`]), so that the autovectorised loops of a release build without
/// `target-cpu=native` still use the wide registers. The body must be safe code; its
/// arguments are passed through unchanged.
macro_rules! simd_dispatch {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $body:block) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) {
            #[inline(always)]
            fn body($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                unsafe fn avx512($($arg: $ty),*) {
                    body($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2($($arg: $ty),*) {
                    body($($arg),*)
                }
                match $crate::simd::level() {
                    // SAFETY: the CPU has the features the function was compiled for.
                    $crate::simd::Level::Avx512 => return unsafe { avx512($($arg),*) },
                    // SAFETY: as above.
                    $crate::simd::Level::Avx2 => return unsafe { avx2($($arg),*) },
                    $crate::simd::Level::Scalar => {}
                }
            }
            body($($arg),*)
        }
    };
}
pub(crate) use simd_dispatch;

pub use faer::Par;

/// A buffer whose memory could not be had: the bytes it needed. The kernels whose buffers are
/// as large as a model's weights grow them fallibly (the `try_` functions), so that a caller
/// can refuse such a model instead of aborting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AllocError {
    /// The bytes the buffer needed.
    pub bytes: usize,
}

impl std::fmt::Display for AllocError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "cannot allocate {} bytes", self.bytes)
    }
}

impl std::error::Error for AllocError {}

/// Makes room in `v` for `len` values in all, fallibly, so that growing it to `len` then
/// allocates nothing.
pub(crate) fn try_room<T>(v: &mut Vec<T>, len: usize) -> Result<(), AllocError> {
    v.try_reserve_exact(len.saturating_sub(v.len()))
        .map_err(|_| AllocError {
            bytes: len.saturating_mul(std::mem::size_of::<T>()),
        })
}

/// The scalar types the reference kernels run on: f32 (what the engine uses) and f64 (for
/// finite-difference gradient checks).
pub trait Float:
    Copy
    + PartialOrd
    + std::fmt::Debug
    + Send
    + Sync
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
    + std::ops::Neg<Output = Self>
    + std::ops::AddAssign
    + 'static
{
    /// Additive identity.
    const ZERO: Self;
    /// Multiplicative identity.
    const ONE: Self;
    /// The most negative finite value (max pool's "nothing seen yet").
    const MIN: Self;
    /// Converts from f64, rounding.
    fn from_f64(x: f64) -> Self;
    /// Converts to f64, exactly.
    fn to_f64(self) -> f64;
    /// Square root.
    fn sqrt(self) -> Self;
    /// e^self.
    fn exp(self) -> Self;
}

macro_rules! impl_float {
    ($t:ty) => {
        impl Float for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            const MIN: Self = <$t>::MIN;
            fn from_f64(x: f64) -> Self {
                x as $t
            }
            fn to_f64(self) -> f64 {
                self as f64
            }
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            fn exp(self) -> Self {
                <$t>::exp(self)
            }
        }
    };
}
impl_float!(f32);
impl_float!(f64);

/// Sets every value of `x` to zero, on `par`'s threads where `x` is large: training clears
/// its gradient buffers every step (tens of MB at 416x128, batch 8), which one thread writes
/// at a fraction of the memory's bandwidth.
pub fn zero(par: Par, x: &mut [f32]) {
    use rayon::prelude::*;
    const CHUNK: usize = 1 << 16;
    if parallel(par, x.len()) {
        x.par_chunks_mut(CHUNK).for_each(|c| c.fill(0.0));
    } else {
        x.fill(0.0);
    }
}

/// Whether a kernel may use its rayon loops: only for a parallel setting, and only where the
/// work is large enough to pay for the fork.
pub(crate) fn parallel(par: Par, work: usize) -> bool {
    par.degree() > 1 && work >= 1 << 15
}

/// Calls `f` on each `(index, chunk)` of `data` cut into chunks of `chunk_len` values (the
/// last may be shorter): on rayon's threads when `parallel`, else in order on this one. The
/// form of every kernel whose output splits into chunks that one call writes alone.
#[inline]
pub(crate) fn for_each_chunk_mut<T: Send>(
    parallel: bool,
    data: &mut [T],
    chunk_len: usize,
    f: impl Fn((usize, &mut [T])) + Send + Sync,
) {
    use rayon::prelude::*;
    if parallel {
        data.par_chunks_mut(chunk_len).enumerate().for_each(f);
    } else {
        data.chunks_mut(chunk_len).enumerate().for_each(f);
    }
}

#[cfg(test)]
pub(crate) mod testing {
    //! Shared helpers for the kernels' tests.

    use crate::im2col::ConvGeometry;
    use proptest::prelude::*;

    /// A 3x3 convolution of stride 1 padded by one pixel ("same"): the geometry the direct
    /// and Winograd paths compute.
    pub fn same_3x3(channels: usize, height: usize, width: usize) -> ConvGeometry {
        ConvGeometry {
            channels,
            height,
            width,
            kernel: 3,
            stride: 1,
            pad: 1,
        }
    }

    /// Geometries whose window fits: channels and kernel drawn from the lists, height and
    /// width from `sides`, stride 1 or 2, padding 0 or 1.
    pub fn geometries(
        channels: Vec<usize>,
        sides: std::ops::Range<usize>,
        kernels: Vec<usize>,
    ) -> impl Strategy<Value = ConvGeometry> {
        (
            prop::sample::select(channels),
            sides.clone(),
            sides,
            prop::sample::select(kernels),
            1usize..3,
            0usize..2,
        )
            .prop_map(
                |(channels, height, width, kernel, stride, pad)| ConvGeometry {
                    channels,
                    height,
                    width,
                    kernel,
                    stride,
                    pad,
                },
            )
            .prop_filter("window must fit", |g| g.is_valid())
    }

    /// Deterministic values in [-1, 1) from a seed (SplitMix64), as f32 and f64 copies.
    pub fn random(len: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..len)
            .map(|_| {
                s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
                let mut z = s;
                z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                z ^= z >> 31;
                ((z >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    /// Widens to f64.
    pub fn to_f64(x: &[f32]) -> Vec<f64> {
        x.iter().map(|&v| v as f64).collect()
    }

    /// Largest |a - b| / max(1, |b|): relative for large values, absolute near zero.
    pub fn max_rel_err(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs() / y.abs().max(1.0))
            .fold(0.0, f32::max)
    }

    /// The parallel settings every property test runs under: sequential, and two threads.
    pub fn pars() -> [faer::Par; 2] {
        [faer::Par::Seq, faer::Par::rayon(2)]
    }

    /// Runs `check` under each SIMD level this process can run ([`crate::simd::runnable`]),
    /// for the kernels whose every path a test covers.
    pub fn at_every_level(mut check: impl FnMut()) {
        for level in crate::simd::runnable() {
            crate::simd::with_level(level, &mut check);
        }
    }

    /// Central finite differences of `loss` at `x`, in f64.
    pub fn numeric_gradient(x: &[f64], h: f64, mut loss: impl FnMut(&[f64]) -> f64) -> Vec<f64> {
        let mut x = x.to_vec();
        (0..x.len())
            .map(|i| {
                let orig = x[i];
                x[i] = orig + h;
                let up = loss(&x);
                x[i] = orig - h;
                let down = loss(&x);
                x[i] = orig;
                (up - down) / (2.0 * h)
            })
            .collect()
    }

    /// Asserts that `analytic` is the gradient of `loss` at `x`: that it agrees with central
    /// finite differences of step 1e-5 (for losses of order one in f64) to `tol`, as
    /// [`assert_close_f64`] compares.
    pub fn assert_gradient(
        what: &str,
        analytic: &[f64],
        x: &[f64],
        tol: f64,
        loss: impl FnMut(&[f64]) -> f64,
    ) {
        assert_close_f64(what, analytic, &numeric_gradient(x, 1e-5, loss), tol);
    }

    /// Asserts two gradients agree to `tol` relative to the larger of their magnitudes.
    pub fn assert_close_f64(what: &str, analytic: &[f64], numeric: &[f64], tol: f64) {
        assert_eq!(analytic.len(), numeric.len(), "{what}: lengths differ");
        for (i, (a, n)) in analytic.iter().zip(numeric).enumerate() {
            let scale = a.abs().max(n.abs()).max(1e-3);
            assert!(
                (a - n).abs() / scale < tol,
                "{what}[{i}]: analytic {a} vs numeric {n}"
            );
        }
    }
}
