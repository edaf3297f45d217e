//! Robust statistics on f64 samples. Quantiles interpolate linearly between order statistics
//! (numpy's default), so results match the reference tools exactly. Non-finite values are
//! ignored.

/// Finite values of `xs`, sorted ascending.
pub fn sorted_finite(xs: &[f64]) -> Vec<f64> {
    let mut v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(|a, b| a.total_cmp(b));
    v
}

/// Quantile `q ∈ [0, 1]` of an ascending slice (linear interpolation). `None` when empty.
pub fn quantile_sorted(sorted: &[f64], q: f64) -> Option<f64> {
    let (lo, hi, frac) = rank_position(sorted.len(), q)?;
    Some(sorted[lo] + (sorted[hi] - sorted[lo]) * frac)
}

/// Where quantile `q` falls among `n` ascending values: the order statistics below and above
/// and the fraction between them (numpy's linear rule). `None` when `n` is 0.
fn rank_position(n: usize, q: f64) -> Option<(usize, usize, f64)> {
    if n == 0 {
        return None;
    }
    let pos = q.clamp(0.0, 1.0) * (n - 1) as f64;
    let lo = pos.floor() as usize;
    Some((lo, pos.ceil() as usize, pos - lo as f64))
}

/// Quantile of the finite values of `xs`: the same value as [`quantile_sorted`] of
/// [`sorted_finite`], found by selection (linear time) instead of a sort; the fused depth maps'
/// medians take 10⁵ values each.
pub fn quantile(xs: &[f64], q: f64) -> Option<f64> {
    let mut v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    let (lo, hi, frac) = rank_position(v.len(), q)?;
    let (_, &mut lo_val, upper) = v.select_nth_unstable_by(lo, |a, b| a.total_cmp(b));
    // The next order statistic is the smallest of those above (total order, as the sort).
    let hi_val = if hi > lo {
        upper
            .iter()
            .copied()
            .min_by(|a, b| a.total_cmp(b))
            .unwrap_or(lo_val)
    } else {
        lo_val
    };
    Some(lo_val + (hi_val - lo_val) * frac)
}

/// Median of the finite values of `xs`.
pub fn median(xs: &[f64]) -> Option<f64> {
    quantile(xs, 0.5)
}

/// Mean of the finite values of `xs`.
pub fn mean(xs: &[f64]) -> Option<f64> {
    let (sum, n) = xs
        .iter()
        .filter(|x| x.is_finite())
        .fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// Root mean square of the finite values of `xs`.
pub fn rms(xs: &[f64]) -> Option<f64> {
    let (sum, n) = xs
        .iter()
        .filter(|x| x.is_finite())
        .fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
    (n > 0).then(|| (sum / n as f64).sqrt())
}

/// Median absolute deviation from the median.
pub fn mad(xs: &[f64]) -> Option<f64> {
    let m = median(xs)?;
    let dev: Vec<f64> = xs
        .iter()
        .filter(|x| x.is_finite())
        .map(|x| (x - m).abs())
        .collect();
    median(&dev)
}

/// Quantile of f32 samples (confidence maps), computed in f64. Uses selection, O(n).
pub fn quantile_f32(xs: &[f32], q: f64) -> Option<f32> {
    quantile_of_f32_values(xs.iter().copied(), q).map(|x| x as f32)
}

/// Quantile of the finite f32 values an iterator yields (a map's values where a mask holds,
/// say), in f64: the value [`quantile`] gives for the same values widened to f64, found by
/// selection among them copied once (not widened: a depth map has 2·10⁵ values).
pub fn quantile_of_f32_values(values: impl Iterator<Item = f32>, q: f64) -> Option<f64> {
    let mut v: Vec<f32> = values.filter(|x| x.is_finite()).collect();
    let (lo, _, frac) = rank_position(v.len(), q)?;
    let (_, lo_val, upper) = v.select_nth_unstable_by(lo, |a, b| a.total_cmp(b));
    let lo_val = *lo_val as f64;
    // The next order statistic is the smallest of those above (total order, as the sort).
    let hi_val = if frac > 0.0 {
        upper
            .iter()
            .copied()
            .min_by(|a, b| a.total_cmp(b))
            .map_or(lo_val, f64::from)
    } else {
        lo_val
    };
    Some(lo_val + (hi_val - lo_val) * frac)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn selection_gives_the_sorted_quantile(
            xs in prop::collection::vec(prop_oneof![-1e3f64..1e3, Just(0.0), Just(-0.0), Just(f64::NAN), Just(1.5)], 0..300),
            q in 0.0f64..=1.0,
        ) {
            let want = quantile_sorted(&sorted_finite(&xs), q);
            prop_assert_eq!(quantile(&xs, q).map(f64::to_bits), want.map(f64::to_bits));
        }
    }

    #[test]
    fn matches_numpy_linear_quantiles() {
        let xs = [3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0];
        // numpy.quantile(xs, [0, .25, .5, .9, 1]) = [1, 1.75, 3.5, 6.9, 9]
        assert_eq!(quantile(&xs, 0.0), Some(1.0));
        assert!((quantile(&xs, 0.25).unwrap() - 1.75).abs() < 1e-12);
        assert!((median(&xs).unwrap() - 3.5).abs() < 1e-12);
        assert!((quantile(&xs, 0.9).unwrap() - 6.9).abs() < 1e-12);
        assert_eq!(quantile(&xs, 1.0), Some(9.0));
        assert_eq!(median(&[]), None);
        assert_eq!(median(&[f64::NAN, 2.0]), Some(2.0));
        assert!((rms(&[3.0, 4.0]).unwrap() - 12.5f64.sqrt()).abs() < 1e-12);
        assert_eq!(mad(&[1.0, 2.0, 3.0, 4.0, 100.0]), Some(1.0));
    }

    proptest! {
        #[test]
        fn f32_samples_give_the_quantile_of_their_widened_values(
            xs in prop::collection::vec(prop_oneof![-1e3f32..1e3, 1e-3f32..1e2, Just(0.0f32), Just(-0.0f32), Just(f32::NAN), Just(1.5f32)], 0..300),
            q in 0.0f64..=1.0,
        ) {
            let wide: Vec<f64> = xs.iter().map(|&x| x as f64).collect();
            prop_assert_eq!(quantile_of_f32_values(xs.iter().copied(), q).map(f64::to_bits), quantile(&wide, q).map(f64::to_bits));
        }

        #[test]
        fn filtered_f32_values_give_the_quantile_of_their_widened_values(
            xs in prop::collection::vec(prop_oneof![
                -1e3f32..1e3, 99.0f32..101.0, Just(100.0f32), Just(0.0f32), Just(-0.0f32),
                Just(f32::NAN), Just(f32::INFINITY), Just(f32::MIN_POSITIVE), Just(-f32::MAX),
                Just(f32::MAX)], 0..600),
            q in prop_oneof![0.0f64..=1.0, Just(0.0), Just(0.25), Just(0.5), Just(1.0)],
            keep_below in -2e3f32..2e3,
        ) {
            // Through a filter, as the callers use it (a map's values where a mask holds).
            let wide: Vec<f64> = xs.iter().map(|&x| x as f64).collect();
            let kept: Vec<f64> = wide.iter().copied().filter(|&x| x < keep_below as f64).collect();
            prop_assert_eq!(
                quantile_of_f32_values(xs.iter().copied().filter(|&x| x < keep_below), q)
                    .map(f64::to_bits),
                quantile(&kept, q).map(f64::to_bits)
            );
        }

        #[test]
        fn f32_selection_agrees_with_sort(xs in prop::collection::vec(-1e3f32..1e3, 1..200), q in 0.0f64..1.0) {
            let as64: Vec<f64> = xs.iter().map(|&x| x as f64).collect();
            let a = quantile(&as64, q).unwrap();
            let b = quantile_f32(&xs, q).unwrap() as f64;
            prop_assert!((a - b).abs() < 1e-3 * (1.0 + a.abs()));
        }

        #[test]
        fn quantile_is_monotone(xs in prop::collection::vec(-1e3f64..1e3, 1..100), a in 0.0f64..1.0, b in 0.0f64..1.0) {
            let (lo, hi) = if a < b { (a, b) } else { (b, a) };
            prop_assert!(quantile(&xs, lo).unwrap() <= quantile(&xs, hi).unwrap());
        }
    }
}
