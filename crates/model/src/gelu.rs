//! GELU with the exact (erf) form, `0.5·x·(1 + erf(x/√2))`, vectorised on the CPU. candle
//! evaluates erf with scalar libm calls, which took about 6% of a Pi3X forward (`perf`); here
//! erfc comes from the Numerical Recipes rational approximation (fractional error < 1.2e-7;
//! under 3e-6 relative in f32, tested) with the base-2 polynomial exp of the fused attention,
//! in loops the compiler turns into SIMD.

use crate::fused_attention::exp2_scalar;
use candle_core::Tensor;
use rayon::prelude::*;

/// Elements per parallel task.
const TASK: usize = 1 << 14;

/// Coefficients of erfc(z) ≈ t·exp(−z² + P(t)), t = 1 / (1 + z/2), z ≥ 0 (Numerical Recipes
/// `erfcc`), highest power first, as published (f32 rounds the last digits).
#[allow(clippy::excessive_precision)]
const P: [f32; 10] = [
    0.170_872_77,
    -0.822_152_23,
    1.488_515_87,
    -1.135_203_98,
    0.278_868_07,
    -0.186_288_06,
    0.096_784_18,
    0.374_091_96,
    1.000_023_68,
    -1.265_512_23,
];

/// `0.5·x·(1 + erf(x/√2))` of one value.
#[inline(always)]
fn gelu_one(x: f32) -> f32 {
    let z = (x * std::f32::consts::FRAC_1_SQRT_2).abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let mut p = P[0];
    for &c in &P[1..] {
        p = p * t + c;
    }
    let erfc = t * exp2_scalar((p - z * z) * std::f32::consts::LOG2_E);
    // 1 + erf(x/√2) is 2 − erfc for x ≥ 0 and erfc(|x|/√2) for x < 0, without cancellation.
    let one_plus_erf = if x >= 0.0 { 2.0 - erfc } else { erfc };
    0.5 * x * one_plus_erf
}

// Always inlined: the copies below are compiled with their target features only if the loop is
// inlined into them (an out-of-line call would run the baseline SSE code, as `perf` showed).
#[inline(always)]
fn gelu_slice(xs: &mut [f32]) {
    xs.iter_mut().for_each(|x| *x = gelu_one(*x));
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn gelu_slice_avx512(xs: &mut [f32]) {
    gelu_slice(xs)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn gelu_slice_avx2(xs: &mut [f32]) {
    gelu_slice(xs)
}

fn gelu_in_place(xs: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        let avx512 = std::arch::is_x86_feature_detected!("avx512f");
        let avx2 = std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma");
        xs.par_chunks_mut(TASK).for_each(|c| {
            // SAFETY: each copy runs only where the CPU has its features.
            unsafe {
                if avx512 {
                    gelu_slice_avx512(c)
                } else if avx2 {
                    gelu_slice_avx2(c)
                } else {
                    gelu_slice(c)
                }
            }
        });
    }
    #[cfg(not(target_arch = "x86_64"))]
    xs.par_chunks_mut(TASK).for_each(gelu_slice);
}

/// GELU (erf form) of `x`: the vectorised kernel for f32 on the CPU, candle's elsewhere and
/// wherever a gradient is needed.
pub fn gelu_erf(x: &Tensor) -> candle_core::Result<Tensor> {
    if x.device().is_cpu() && x.dtype() == candle_core::DType::F32 && !x.track_op() {
        crate::cpu_map::map_f32(x, "gelu-erf", gelu_in_place)
    } else {
        x.gelu_erf()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// erf by its Taylor series in f64 (exact to ~1e-13 for |x| ≤ 3).
    fn erf64(x: f64) -> f64 {
        let mut sum = 0.0;
        let mut term = x;
        for n in 0..200 {
            sum += term / (2 * n + 1) as f64;
            term *= -x * x / (n + 1) as f64;
        }
        2.0 / std::f64::consts::PI.sqrt() * sum
    }

    #[test]
    fn matches_the_exact_gelu() {
        // |x| ≤ 4 (x/√2 ≤ 2.83, where the series is exact): relative error, absolute near 0.
        let mut worst = 0f64;
        for i in -4_000..=4_000 {
            let x = i as f32 * 1e-3;
            let want = 0.5 * x as f64 * (1.0 + erf64(x as f64 / std::f64::consts::SQRT_2));
            let err = (gelu_one(x) as f64 - want).abs() / want.abs().max(1e-3);
            worst = worst.max(err);
        }
        // The approximation's 1.2e-7 plus f32 rounding of z² in the exponent (z² ≤ 8: up to
        // 5e-7) and of exp2 (4e-7).
        assert!(worst < 3e-6, "worst error {worst:e}");
        // Beyond, GELU(−x) is a small negative tail (below 1.3e-4 in magnitude) and
        // GELU(x) − GELU(−x) = x exactly.
        for i in 4_000..=12_000 {
            let x = i as f32 * 1e-3;
            let tail = gelu_one(-x);
            assert!((-1.3e-4..=0.0).contains(&tail), "{x}: {tail}");
            assert!(
                (gelu_one(x) - tail - x).abs() <= 4.0 * f32::EPSILON * x,
                "{x}"
            );
        }
    }

    #[test]
    fn the_op_equals_candles_gelu_to_float_precision() {
        let x = Tensor::arange(-4000f32, 4000.0, &candle_core::Device::Cpu)
            .unwrap()
            .affine(1.0 / 500.0, 0.0)
            .unwrap();
        let ours = gelu_erf(&x).unwrap();
        let theirs = x.gelu_erf().unwrap();
        let diff = (ours - theirs)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(diff < 2e-6, "{diff:e}");
    }
}
