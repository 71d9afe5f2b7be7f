//! The f32 FMA peak of this machine, measured, so that a GEMM's GFLOP/s can be read as a
//! fraction of what the cores can do rather than against a datasheet figure (a shared or
//! virtualised CPU runs at a clock no datasheet names).
//!
//! Two measurements, both on every thread of rayon's pool (the one the kernels use):
//! * **FMA throughput**: a loop of independent vector FMAs (12 accumulators, more than
//!   latency × FMA ports on any current x86 core, so the ports never wait), AVX-512F where the
//!   CPU has it (and `VLA_CPU` allows it), else AVX2 + FMA;
//! * **clock**: a chain of dependent integer adds, one per cycle on every x86 core since the
//!   P6, so adds per second is the core clock. Clock × FLOP/cycle (2 FMA ports × lanes × 2)
//!   is the theoretical peak beside the measured one.

use std::time::Instant;

use rayon::prelude::*;

/// What [`measure`] found, all threads together.
#[derive(Debug, Clone, Copy)]
pub struct Peak {
    /// Vector lanes of the FMA loop (16: AVX-512F, 8: AVX2, 0: none on this CPU).
    pub lanes: usize,
    /// Measured FMA-loop GFLOP/s over all threads.
    pub fma_gflops: f64,
    /// Measured clock of one thread, GHz (dependent integer adds per ns).
    pub clock_ghz: f64,
    pub threads: usize,
}

impl Peak {
    /// Clock × threads × 2 FMA ports × lanes × 2 FLOP: the peak of two FMA units per core
    /// (Zen 2–4, Skylake-SP Gold/Platinum and later; one-port AVX-512 parts reach half).
    pub fn theoretical_gflops(&self) -> f64 {
        self.clock_ghz * self.threads as f64 * 2.0 * self.lanes as f64 * 2.0
    }
}

/// Measures the FMA peak and the clock, taking the best of a few repetitions of each (a shared
/// machine only ever makes them slower).
pub fn measure() -> Peak {
    let threads = rayon::current_num_threads();
    let lanes = lanes();
    let best = |f: &(dyn Fn() -> f64 + Sync)| (0..5).map(|_| f()).fold(0.0, f64::max);
    let fma_gflops = best(&|| {
        let started = Instant::now();
        let flop: f64 = (0..threads).into_par_iter().map(|_| fma_loop()).sum();
        flop / started.elapsed().as_secs_f64() / 1e9
    });
    let clock_ghz = best(&clock_ghz);
    Peak {
        lanes,
        fma_gflops,
        clock_ghz,
        threads,
    }
}

/// FMA iterations per call: ~0.1 s at a few GHz (the clock loop runs 32 adds per one).
const ITERATIONS: usize = 20_000_000;
/// Independent accumulators: more than latency (4–5 cycles) × 2 FMA ports.
const CHAINS: usize = 12;

#[cfg(target_arch = "x86_64")]
fn lanes() -> usize {
    match vla_kernels::cpu::level() {
        l if l >= vla_kernels::cpu::CpuLevel::Avx512 => 16,
        l if l >= vla_kernels::cpu::CpuLevel::Avx2 => 8,
        _ => 0,
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn lanes() -> usize {
    0
}

/// FLOPs one thread's FMA loop performed.
fn fma_loop() -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: each loop runs only where `lanes` found its instructions.
        match lanes() {
            16 => return unsafe { x86::fma_avx512() },
            8 => return unsafe { x86::fma_avx2() },
            _ => {}
        }
    }
    0.0
}

/// One thread's clock in GHz: dependent adds per nanosecond.
fn clock_ghz() -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        let started = Instant::now();
        let adds = x86::dependent_adds();
        adds / started.elapsed().as_secs_f64() / 1e9
    }
    #[cfg(not(target_arch = "x86_64"))]
    0.0
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{CHAINS, ITERATIONS};
    use std::arch::x86_64::*;

    macro_rules! fma_loop {
        ($name:ident, $feature:literal, $vec:ty, $lanes:literal, $set1:ident, $fmadd:ident, $add:ident, $cvt:ident) => {
            #[target_feature(enable = $feature)]
            pub(super) unsafe fn $name() -> f64 {
                let a = $set1(0.999_999);
                let b = $set1(1e-7);
                let mut acc: [$vec; CHAINS] = [$set1(1.0); CHAINS];
                for _ in 0..ITERATIONS {
                    for v in acc.iter_mut() {
                        *v = $fmadd(*v, a, b);
                    }
                }
                // Sum the accumulators into something observed, so no FMA is dead code.
                let mut s = acc[0];
                for v in &acc[1..] {
                    s = $add(s, *v);
                }
                std::hint::black_box($cvt(s));
                (ITERATIONS * CHAINS * $lanes * 2) as f64
            }
        };
    }

    #[target_feature(enable = "avx2,fma")]
    unsafe fn first_f32_256(v: __m256) -> f32 {
        _mm256_cvtss_f32(v)
    }
    #[target_feature(enable = "avx512f")]
    unsafe fn first_f32_512(v: __m512) -> f32 {
        _mm512_cvtss_f32(v)
    }

    fma_loop!(
        fma_avx2,
        "avx2,fma",
        __m256,
        8,
        _mm256_set1_ps,
        _mm256_fmadd_ps,
        _mm256_add_ps,
        first_f32_256
    );
    fma_loop!(
        fma_avx512,
        "avx512f",
        __m512,
        16,
        _mm512_set1_ps,
        _mm512_fmadd_ps,
        _mm512_add_ps,
        first_f32_512
    );

    /// Runs a chain of dependent adds (each needs the previous one's result, so one retires
    /// per cycle) and returns how many.
    pub(super) fn dependent_adds() -> f64 {
        const PER_LOOP: usize = 64;
        let loops = ITERATIONS / 2;
        let mut x: u64 = 0;
        for _ in 0..loops {
            // SAFETY: register-only arithmetic on `x`.
            unsafe {
                std::arch::asm!(
                    ".rept 64",
                    "add {x}, 1",
                    ".endr",
                    x = inout(reg) x,
                    options(nomem, nostack, pure)
                );
            }
        }
        std::hint::black_box(x);
        (loops * PER_LOOP) as f64
    }
}
