//! The row work of the online softmax: the maximum of a row of scores and, in place,
//! `2^((s − m)·c)` with the row sum. Written over fixed-width lane arrays so the compiler turns
//! it into SIMD; compiled three times (AVX-512, AVX2 + FMA, baseline) and picked at run time,
//! because the workspace builds for the baseline x86-64 target.

/// Lanes per accumulator: one AVX-512 register, two AVX2 registers.
const LANES: usize = 16;

/// Adding then subtracting 1.5·2^23 rounds an f32 in (−2^22, 2^22) to the nearest integer.
const ROUND_MAGIC: f32 = 12_582_912.0;

/// Below this exponent 2^y is under f32's normal range; the softmax weight is zero for all
/// purposes (the row maximum contributes 1).
const EXP2_FLOOR: f32 = -126.0;

/// Taylor coefficients of 2^f = e^(f·ln 2) on f ∈ [−½, ½]; the degree-6 remainder is below
/// 1.3e-7 relative, under f32's half ulp for most arguments.
const C1: f32 = std::f32::consts::LN_2;
const C2: f32 = 0.240_226_5;
const C3: f32 = 0.055_504_11;
const C4: f32 = 0.009_618_129;
const C5: f32 = 0.001_333_355_8;
const C6: f32 = 0.000_154_035_3;

/// 2^y for y ≤ ½ (softmax arguments are ≤ 0: scores are shifted by their maximum).
#[inline(always)]
fn exp2_nonpositive(y: f32) -> f32 {
    let y = if y < EXP2_FLOOR { EXP2_FLOOR } else { y };
    let shifted = y + ROUND_MAGIC;
    let n = shifted - ROUND_MAGIC;
    let f = y - n;
    let p = ((((C6 * f + C5) * f + C4) * f + C3) * f + C2) * f;
    let p = (p + C1) * f + 1.0;
    // The low mantissa bits of `shifted` hold n (−126 ≤ n ≤ 0) above 2^22; shifting n + 127
    // into the exponent field gives 2^n. Integer lanes only: a float-to-int cast would not
    // vectorise (Rust's casts saturate).
    let scale = f32::from_bits(shifted.to_bits().wrapping_add(127) << 23);
    p * scale
}

#[inline(always)]
fn row_max_body(row: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; LANES];
    let mut chunks = row.chunks_exact(LANES);
    for chunk in &mut chunks {
        for (a, &s) in acc.iter_mut().zip(chunk) {
            *a = if s > *a { s } else { *a };
        }
    }
    let mut m = f32::NEG_INFINITY;
    for &s in acc.iter().chain(chunks.remainder()) {
        m = if s > m { s } else { m };
    }
    m
}

#[inline(always)]
fn exp_sum_body(row: &mut [f32], max: f32, c: f32) -> f32 {
    let mut acc = [0f32; LANES];
    let mut chunks = row.chunks_exact_mut(LANES);
    for chunk in &mut chunks {
        for (a, s) in acc.iter_mut().zip(chunk.iter_mut()) {
            *s = exp2_nonpositive((*s - max) * c);
            *a += *s;
        }
    }
    let mut tail = 0f32;
    for s in chunks.into_remainder() {
        *s = exp2_nonpositive((*s - max) * c);
        tail += *s;
    }
    // A fixed summation order, whatever the CPU or thread count.
    let mut width = LANES / 2;
    while width > 0 {
        for i in 0..width {
            acc[i] += acc[i + width];
        }
        width /= 2;
    }
    acc[0] + tail
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    #[target_feature(enable = "avx512f")]
    pub unsafe fn row_max_avx512(row: &[f32]) -> f32 {
        super::row_max_body(row)
    }
    #[target_feature(enable = "avx512f")]
    pub unsafe fn exp_sum_avx512(row: &mut [f32], max: f32, c: f32) -> f32 {
        super::exp_sum_body(row, max, c)
    }
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn row_max_avx2(row: &[f32]) -> f32 {
        super::row_max_body(row)
    }
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn exp_sum_avx2(row: &mut [f32], max: f32, c: f32) -> f32 {
        super::exp_sum_body(row, max, c)
    }
}

/// Which compiled copy of the row kernels this CPU runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RowKernels {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    Portable,
}

impl RowKernels {
    /// The widest copy the CPU supports.
    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Self::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Self::Avx2;
            }
        }
        Self::Portable
    }

    /// Maximum of a row (−∞ for an empty row).
    #[inline]
    pub fn row_max(self, row: &[f32]) -> f32 {
        match self {
            // SAFETY: `detect` chose this variant only where the CPU has the features.
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => unsafe { x86::row_max_avx512(row) },
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => unsafe { x86::row_max_avx2(row) },
            Self::Portable => row_max_body(row),
        }
    }

    /// Replaces each score `s` by `2^((s − max)·c)` and returns the row sum.
    #[inline]
    pub fn exp_sum(self, row: &mut [f32], max: f32, c: f32) -> f32 {
        match self {
            // SAFETY: as in `row_max`.
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => unsafe { x86::exp_sum_avx512(row, max, c) },
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => unsafe { x86::exp_sum_avx2(row, max, c) },
            Self::Portable => exp_sum_body(row, max, c),
        }
    }
}

/// 2^y for y ≤ ½ with the same polynomial (the rescaling of the running sums, GELU's erfc);
/// inlined so that loops over it vectorise.
#[inline(always)]
pub fn exp2_scalar(y: f32) -> f32 {
    exp2_nonpositive(y)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp2_matches_std_to_float_precision() {
        let mut worst = 0f64;
        for i in 0..=200_000 {
            let y = -(i as f32) * 1e-3; // 0 … −200, past the floor
            let got = exp2_nonpositive(y) as f64;
            let want = (y as f64).exp2();
            if want > f32::MIN_POSITIVE as f64 {
                worst = worst.max((got - want).abs() / want);
            } else {
                assert!(got <= 2.0 * f32::MIN_POSITIVE as f64, "y = {y}: {got}");
            }
        }
        assert!(worst < 4e-7, "worst relative error {worst:e}");
    }

    #[test]
    fn every_kernel_copy_gives_the_same_max_and_sums() {
        let row: Vec<f32> = (0..1037)
            .map(|i| ((i * 7919) % 1000) as f32 * 0.013 - 6.0)
            .collect();
        let max = row.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        let c = 0.125 * std::f32::consts::LOG2_E;
        let want: f64 = row.iter().map(|&s| (((s - max) * c) as f64).exp2()).sum();
        let detected = RowKernels::detect();
        for kernels in [detected, RowKernels::Portable] {
            assert_eq!(kernels.row_max(&row), max);
            let mut r = row.clone();
            let sum = kernels.exp_sum(&mut r, max, c) as f64;
            assert!(
                (sum - want).abs() / want < 1e-6,
                "{kernels:?}: {sum} vs {want}"
            );
        }
        assert_eq!(RowKernels::Portable.row_max(&[]), f32::NEG_INFINITY);
    }
}
