//! The machine's multiply-accumulate ceilings, measured rather than assumed.
//!
//! A core's int8 rate depends on more than its ISA: Zen 1 splits every
//! 256-bit `vpmaddwd` into two halves on one pipe (8 MACs a cycle, the
//! same as its f32 FMA), Zen 3 and recent Intel cores issue two a cycle
//! (32). So `bench infer` times the instruction its kernels multiply with,
//! and the f32 FMA an f32 engine would use, in independent chains that
//! keep the pipes full, and reports both: whether int8 can be twice as
//! fast as f32 on this machine is read off their ratio.

use std::time::Instant;
use vrb_core::nn::Isa;

/// One machine's ceilings, GMAC/s on one core.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Ceilings {
    /// The int8 path's multiply instruction at full issue: `vpmaddwd`
    /// (AVX2, 16 MACs a 256-bit instruction) or `vpdpbusd` (VNNI, 32).
    pub int8_gmacs: f64,
    /// `vfmadd231ps` at full issue (8 MACs a 256-bit instruction).
    pub f32_gmacs: f64,
    /// Core clock from a chain of dependent adds (one a cycle).
    pub clock_ghz: f64,
}

impl Ceilings {
    /// int8 MACs per cycle at the ceiling.
    pub fn int8_macs_per_cycle(&self) -> f64 {
        self.int8_gmacs / self.clock_ghz
    }

    /// `int8_gmacs / f32_gmacs`: 2 where int8 has twice f32's rate.
    pub fn int8_over_f32(&self) -> f64 {
        self.int8_gmacs / self.f32_gmacs
    }
}

/// Chains per loop: more than the latency times the issue rate of each
/// instruction timed (5 x 2 on today's cores).
const CHAINS: usize = 10;
/// Loop iterations per timing: ~10 ms at 8 MACs a cycle.
const ITERS: u64 = 1 << 20;
/// Timings per figure; the fastest counts (the least disturbed).
const TRIES: usize = 5;

/// The ceilings of `isa`'s multiply on this core, if it has a timed one
/// (x86-64 paths whose instructions the CPU has).
pub fn measure(isa: Isa) -> Option<Ceilings> {
    #[cfg(target_arch = "x86_64")]
    {
        if !(isa.available() && std::arch::is_x86_feature_detected!("fma")) {
            return None;
        }
        let int8 = match isa {
            // SAFETY (each arm): `available()` confirmed the features.
            Isa::Avx2 => best_rate(16.0, || unsafe { x86::madd_chains(ITERS) }),
            Isa::AvxVnni => best_rate(32.0, || unsafe { x86::dpbusd_avx_chains(ITERS) }),
            Isa::Avx512Vnni => best_rate(32.0, || unsafe { x86::dpbusd_evex_chains(ITERS) }),
            _ => return None,
        };
        // SAFETY: FMA detected above.
        let f32 = best_rate(8.0, || unsafe { x86::fma_chains(ITERS) });
        Some(Ceilings {
            int8_gmacs: int8,
            f32_gmacs: f32,
            clock_ghz: clock_ghz(),
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = isa;
        None
    }
}

/// GMAC/s of `run` (which issues `ITERS * CHAINS` instructions of
/// `macs_each`), the best of [`TRIES`].
fn best_rate(macs_each: f64, mut run: impl FnMut()) -> f64 {
    let macs = macs_each * (ITERS as usize * CHAINS) as f64;
    best_seconds(&mut run).map_or(f64::NAN, |s| macs / s / 1e9)
}

fn best_seconds(run: &mut impl FnMut()) -> Option<f64> {
    (0..TRIES)
        .map(|_| {
            let t = Instant::now();
            run();
            t.elapsed().as_secs_f64()
        })
        .min_by(f64::total_cmp)
        .filter(|&s| s > 0.0)
}

/// Cycles a second from [`CHAINS`] x [`ITERS`] dependent adds.
#[cfg(target_arch = "x86_64")]
fn clock_ghz() -> f64 {
    let adds = (ITERS as usize * CHAINS) as f64;
    best_seconds(&mut || x86::add_chain(ITERS * CHAINS as u64)).map_or(f64::NAN, |s| adds / s / 1e9)
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::CHAINS;
    use core::arch::x86_64::*;
    use std::hint::black_box;

    /// `n` dependent adds, two a loop iteration (the loop's own decrement
    /// and branch run beside them).
    pub(super) fn add_chain(n: u64) {
        // SAFETY: register arithmetic only.
        unsafe {
            core::arch::asm!(
                "2:", "add {x}, 1", "add {x}, 1", "sub {n}, 1", "jnz 2b",
                x = inout(reg) 0u64 => _,
                n = inout(reg) (n / 2).max(1) => _,
                options(nomem, nostack),
            );
        }
    }

    /// Runs `step` on [`CHAINS`] independent accumulators `n` times and
    /// keeps the result alive.
    macro_rules! chains {
        ($init:expr, $n:expr, |$a:ident| $step:expr) => {{
            let mut acc = [$init; CHAINS];
            for _ in 0..$n {
                for $a in acc.iter_mut() {
                    *$a = $step;
                }
            }
            black_box(acc);
        }};
    }

    /// # Safety
    /// AVX2 available.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn madd_chains(n: u64) {
        let w = black_box(_mm256_set1_epi16(1));
        chains!(_mm256_set1_epi16(1), n, |a| _mm256_madd_epi16(*a, w));
    }

    /// # Safety
    /// AVX2 and AVX-VNNI available.
    #[target_feature(enable = "avx2,avxvnni")]
    pub(super) unsafe fn dpbusd_avx_chains(n: u64) {
        let (x, w) = black_box((_mm256_set1_epi8(1), _mm256_set1_epi8(1)));
        chains!(_mm256_setzero_si256(), n, |a| _mm256_dpbusd_avx_epi32(
            *a, x, w
        ));
    }

    /// # Safety
    /// AVX512-VNNI and AVX512-VL available.
    #[target_feature(enable = "avx2,avx512f,avx512vl,avx512vnni")]
    pub(super) unsafe fn dpbusd_evex_chains(n: u64) {
        let (x, w) = black_box((_mm256_set1_epi8(1), _mm256_set1_epi8(1)));
        chains!(_mm256_setzero_si256(), n, |a| _mm256_dpbusd_epi32(*a, x, w));
    }

    /// # Safety
    /// AVX and FMA available.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn fma_chains(n: u64) {
        let (m, c) = black_box((_mm256_set1_ps(0.5), _mm256_set1_ps(0.25)));
        chains!(_mm256_set1_ps(1.0), n, |a| _mm256_fmadd_ps(*a, m, c));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ceilings_are_measured_where_the_path_runs_and_absent_elsewhere() {
        assert_eq!(measure(Isa::Scalar), None);
        assert_eq!(measure(Isa::Dsp), None);
        for isa in [Isa::Avx2, Isa::AvxVnni, Isa::Avx512Vnni] {
            let Some(c) = measure(isa) else {
                assert!(!isa.available(), "{isa:?} runs here but was not timed");
                continue;
            };
            // Rates, not targets: positive and finite, a clock a CPU has.
            for v in [c.int8_gmacs, c.f32_gmacs] {
                assert!(v.is_finite() && v > 0.0, "{isa:?}: {c:?}");
            }
            assert!((0.2..10.0).contains(&c.clock_ghz), "{c:?}");
        }
    }
}
