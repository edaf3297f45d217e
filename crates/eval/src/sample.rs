//! Seeded sub-sampling without replacement. The kept indices come back in ascending order, so
//! a sample keeps the input order and the same (seed, stream) always keeps the same points.

use geoff3d_core::rng::{choose_sorted, rng_for, Stage};

/// Stream indices of the evaluation's random choices (under `Stage::EvalSample`), numbered
/// like the reference protocol's seeds so a report reads the same way.
pub mod stream {
    pub const PRED_SAMPLE: u64 = 101;
    pub const GT_SAMPLE: u64 = 202;
    pub const ICP_PRED: u64 = 11;
    pub const ICP_GT: u64 = 22;
    /// GT depth frame i uses `GT_FRAME_BASE + i`.
    pub const GT_FRAME_BASE: u64 = 104_729;
    /// Seam edge e uses `SEAM_BASE + e`.
    pub const SEAM_BASE: u64 = 990_017;
}

/// At most `max` distinct indices of `0..n`, chosen uniformly by stream (seed, stream), sorted.
/// All of `0..n` when `n ≤ max`.
pub fn sample_indices(n: usize, max: usize, seed: u64, stream: u64) -> Vec<usize> {
    if n <= max {
        return (0..n).collect();
    }
    choose_sorted(&mut rng_for(seed, Stage::EvalSample, stream), n, max)
}

/// The points at `sample_indices(points.len(), max, seed, stream)`.
pub fn sample_points(points: &[[f64; 3]], max: usize, seed: u64, stream: u64) -> Vec<[f64; 3]> {
    if points.len() <= max {
        return points.to_vec();
    }
    sample_indices(points.len(), max, seed, stream)
        .into_iter()
        .map(|i| points[i])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_are_distinct_sorted_and_reproducible() {
        let a = sample_indices(10_000, 300, 5, stream::PRED_SAMPLE);
        assert_eq!(a.len(), 300);
        assert!(a.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(a, sample_indices(10_000, 300, 5, stream::PRED_SAMPLE));
        assert_ne!(a, sample_indices(10_000, 300, 5, stream::GT_SAMPLE));
        assert_ne!(a, sample_indices(10_000, 300, 6, stream::PRED_SAMPLE));
        assert_eq!(sample_indices(7, 300, 5, 0), (0..7).collect::<Vec<_>>());
        // Roughly uniform: the mean index is near the middle.
        let mean = a.iter().sum::<usize>() as f64 / a.len() as f64;
        assert!((mean - 5000.0).abs() < 600.0, "{mean}");
    }
}
