//! f32 elementary functions for the control cycle.
//!
//! libm's `sinf`/`cosf` evaluate their polynomials in f64 and its `sqrtf`
//! works bit by bit: both are software on a Cortex-M4F, whose FPU is
//! single-precision only. Here: `sqrt` is the FPU's `vsqrt.f32` on Arm hard-float
//! targets (libm elsewhere, which is the SSE instruction on x86), and
//! `sin_cos` is a Cody-Waite reduction to [-pi/4, pi/4] with Cephes' f32
//! minimax polynomials: within 2e-7 of the true value for |x| <= 1e4
//! (tested), against micromath's ~1e-3, which is too coarse for kinematics.

/// Square root (NaN for negative input).
#[inline]
pub fn sqrt(x: f32) -> f32 {
    #[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
    {
        // Stable Rust refuses the `sreg` class on single-precision FPUs (it asks
        // for `vfp2`), so the value goes through r0 and s15.
        let mut bits = x.to_bits();
        // SAFETY: FPU instructions on s15 only; the eabihf ABI guarantees the FPU.
        unsafe {
            core::arch::asm!(
                "vmov s15, r0",
                "vsqrt.f32 s15, s15",
                "vmov r0, s15",
                inout("r0") bits,
                out("s15") _,
                options(pure, nomem, nostack),
            );
        }
        f32::from_bits(bits)
    }
    #[cfg(not(all(target_arch = "arm", target_abi = "eabihf")))]
    {
        libm::sqrtf(x)
    }
}

/// `(sin x, cos x)`. NaN or infinite input gives NaN.
#[inline]
pub fn sin_cos(x: f32) -> (f32, f32) {
    const FRAC_2_PI: f32 = core::f32::consts::FRAC_2_PI;
    // pi/2 split in three so that j * DP1 is exact for moderate j.
    const DP1: f32 = 1.570_312_5;
    const DP2: f32 = 4.837_513e-4;
    const DP3: f32 = 7.549_79e-8;
    let j = libm::rintf(x * FRAC_2_PI);
    let r = ((x - j * DP1) - j * DP2) - j * DP3;
    let z = r * r;
    let s = r + r * z * (-1.666_665_5e-1 + z * (8.332_161e-3 + z * -1.951_529_6e-4));
    let c = 1.0 - 0.5 * z + z * z * (4.166_664_6e-2 + z * (-1.388_731_6e-3 + z * 2.443_315_7e-5));
    // Quadrant from j (NaN/inf casts to 0; r is NaN then and so is the result).
    match (j as i64) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sin_cos_is_accurate() {
        let mut worst = 0.0f64;
        let n = 200_000;
        for i in 0..=n {
            let x = -1e4 + 2e4 * i as f64 / n as f64;
            let xf = x as f32;
            let (s, c) = sin_cos(xf);
            let xd = xf as f64;
            worst = worst
                .max((s as f64 - xd.sin()).abs())
                .max((c as f64 - xd.cos()).abs());
        }
        // Dense near the joint range too.
        for i in 0..=n {
            let xf = -7.0 + 14.0 * i as f32 / n as f32;
            let (s, c) = sin_cos(xf);
            let xd = xf as f64;
            worst = worst
                .max((s as f64 - xd.sin()).abs())
                .max((c as f64 - xd.cos()).abs());
        }
        assert!(worst < 2e-7, "worst error {worst}");
        assert!(sin_cos(f32::NAN).0.is_nan() && sin_cos(f32::INFINITY).1.is_nan());
    }

    #[test]
    fn sqrt_matches() {
        for x in [0.0f32, 1e-30, 0.25, 2.0, 1e6, 3.4e38] {
            assert_eq!(sqrt(x), x.sqrt());
        }
        assert!(sqrt(-1.0).is_nan());
    }
}
