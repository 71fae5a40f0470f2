//! The machine's fp32 FMA peak, measured: independent FMA chains on the vector unit of the
//! SIMD level the kernels use (AVX-512, AVX2+FMA, NEON; scalar otherwise), and the processor's
//! name for reports.

use std::time::Instant;

/// The instruction set a peak was measured with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VectorIsa {
    /// x86-64 AVX-512F: 16 lanes.
    Avx512,
    /// x86-64 AVX2 with FMA: 8 lanes.
    Avx2Fma,
    /// AArch64 NEON: 4 lanes.
    Neon,
    /// Scalar fused multiply-adds, where none of the above exists.
    Scalar,
}

impl VectorIsa {
    /// The FMA unit of the kernels' SIMD level in use ([`crate::simd::level`]): the peak their
    /// fast paths can reach. At the scalar level on AArch64 that is NEON, which the compiler
    /// uses for the portable code.
    pub fn in_use() -> Self {
        match crate::simd::level() {
            crate::simd::Level::Avx512 => return Self::Avx512,
            crate::simd::Level::Avx2 => return Self::Avx2Fma,
            crate::simd::Level::Scalar => {}
        }
        #[cfg(target_arch = "aarch64")]
        {
            if std::arch::is_aarch64_feature_detected!("neon") {
                return Self::Neon;
            }
        }
        Self::Scalar
    }

    /// A short name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Self::Avx512 => "AVX-512",
            Self::Avx2Fma => "AVX2+FMA",
            Self::Neon => "NEON",
            Self::Scalar => "scalar",
        }
    }
}

/// Runs `iterations` rounds of independent FMA chains (16, or 12 on AVX2); returns the FLOPs
/// done.
fn fma_chains(isa: VectorIsa, iterations: u64) -> f64 {
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `in_use` found the feature on this processor.
        VectorIsa::Avx512 => unsafe { x86::chains_avx512(iterations) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        VectorIsa::Avx2Fma => unsafe { x86::chains_avx2(iterations) },
        #[cfg(target_arch = "aarch64")]
        // SAFETY: as above.
        VectorIsa::Neon => unsafe { arm::chains_neon(iterations) },
        _ => chains_scalar(iterations),
    }
}

fn chains_scalar(iterations: u64) -> f64 {
    let mut acc = [1.0f32; 16];
    let (a, b) = (
        std::hint::black_box(0.999_999f32),
        std::hint::black_box(1e-7f32),
    );
    for _ in 0..iterations {
        for x in &mut acc {
            *x = x.mul_add(a, b);
        }
    }
    std::hint::black_box(acc);
    (iterations * 16 * 2) as f64
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    #[target_feature(enable = "avx512f")]
    pub unsafe fn chains_avx512(iterations: u64) -> f64 {
        let a = _mm512_set1_ps(std::hint::black_box(0.999_999));
        let b = _mm512_set1_ps(std::hint::black_box(1e-7));
        let mut acc = [_mm512_set1_ps(1.0); 16];
        for _ in 0..iterations {
            for x in &mut acc {
                *x = _mm512_fmadd_ps(*x, a, b);
            }
        }
        std::hint::black_box(acc);
        (iterations * 16 * 16 * 2) as f64
    }

    /// 12 chains, not 16: with `a` and `b` they fill 14 of AVX2's 16 registers, so none
    /// spills to the stack (which would time the spills' loads and stores, not the FMAs);
    /// 12 still cover the FMA latency of both pipes (5 cycles on Zen 2, 4 on Skylake).
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn chains_avx2(iterations: u64) -> f64 {
        const CHAINS: u64 = 12;
        let a = _mm256_set1_ps(std::hint::black_box(0.999_999));
        let b = _mm256_set1_ps(std::hint::black_box(1e-7));
        let mut acc = [_mm256_set1_ps(1.0); CHAINS as usize];
        for _ in 0..iterations {
            for x in &mut acc {
                *x = _mm256_fmadd_ps(*x, a, b);
            }
        }
        std::hint::black_box(acc);
        (iterations * CHAINS * 8 * 2) as f64
    }
}

#[cfg(target_arch = "aarch64")]
mod arm {
    use std::arch::aarch64::*;

    #[target_feature(enable = "neon")]
    pub unsafe fn chains_neon(iterations: u64) -> f64 {
        let a = vdupq_n_f32(std::hint::black_box(0.999_999));
        let b = vdupq_n_f32(std::hint::black_box(1e-7));
        let mut acc = [vdupq_n_f32(1.0); 16];
        for _ in 0..iterations {
            for x in &mut acc {
                *x = vfmaq_f32(b, *x, a);
            }
        }
        std::hint::black_box(acc);
        (iterations * 16 * 4 * 2) as f64
    }
}

/// Measured peak fp32 FMA throughput of `threads` cores together, in GFLOP/s: the best of a few
/// repetitions of about 50 ms each, every thread running its own chains.
pub fn fma_peak_gflops(threads: usize) -> (VectorIsa, f64) {
    let isa = VectorIsa::in_use();
    let threads = threads.max(1);
    let iterations = 20_000_000u64;
    let mut best = 0.0f64;
    for _ in 0..5 {
        let start = Instant::now();
        let flops: f64 = std::thread::scope(|s| {
            let handles: Vec<_> = (0..threads)
                .map(|_| s.spawn(move || fma_chains(isa, iterations)))
                .collect();
            handles.into_iter().map(|h| h.join().unwrap_or(0.0)).sum()
        });
        best = best.max(flops / start.elapsed().as_secs_f64() / 1e9);
    }
    (isa, best)
}

/// The processor's model name as the operating system reports it (`/proc/cpuinfo` on Linux),
/// or "unknown CPU".
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, name)| name.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".to_string())
}

/// One line for benchmark reports: the CPU, and the SIMD level the kernels use against the
/// one the CPU has.
pub fn machine_line() -> String {
    let (used, top) = (crate::simd::level(), crate::simd::detected());
    let capped = if used < top {
        format!(" (capped by ANCHORDIST_SIMD; the CPU has {top})")
    } else {
        String::new()
    };
    format!("CPU: {}; SIMD path: {used}{capped}", cpu_model())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_isa_counts_the_same_work_for_scalar_fallback() {
        assert_eq!(chains_scalar(10), 320.0);
        let (_, gflops) = fma_peak_gflops(1);
        assert!(gflops.is_finite() && gflops > 0.0);
    }
}
