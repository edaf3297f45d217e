//! Point-cloud metrics: accuracy (pred→GT nearest-neighbour distance), completeness
//! (GT→pred), Chamfer-L1 and precision/recall/F-score at fixed thresholds.

use crate::nn::NnIndex;
use geoff3d_core::stats;

/// Distance thresholds τ (m) of precision, recall and F-score.
pub const F_THRESHOLDS: [f64; 4] = [0.5, 1.0, 2.0, 5.0];

/// Summary of a set of nearest-neighbour distances (m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DistanceStats {
    pub mean: f64,
    pub median: f64,
    pub rmse: f64,
    pub p90: f64,
}

impl DistanceStats {
    /// NaN fields for an empty set.
    pub fn of(d: &[f64]) -> DistanceStats {
        let sorted = stats::sorted_finite(d);
        let q = |p: f64| stats::quantile_sorted(&sorted, p).unwrap_or(f64::NAN);
        DistanceStats {
            mean: stats::mean(&sorted).unwrap_or(f64::NAN),
            median: q(0.5),
            rmse: stats::rms(&sorted).unwrap_or(f64::NAN),
            p90: q(0.9),
        }
    }
}

/// Precision, recall and F-score at one threshold.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FScore {
    pub tau: f64,
    pub precision: f64,
    pub recall: f64,
    pub fscore: f64,
}

#[derive(Clone, Debug, PartialEq)]
pub struct CloudMetrics {
    pub accuracy: DistanceStats,
    pub completeness: DistanceStats,
    /// accuracy mean + completeness mean (a sum, as the paper's tables use it).
    pub chamfer_l1: f64,
    pub fscores: Vec<FScore>,
}

fn fraction_within(d: &[f64], tau: f64) -> f64 {
    d.iter().filter(|&&x| x <= tau).count() as f64 / d.len() as f64
}

/// Metrics from the two directed distance sets (both non-empty).
pub fn from_distances(accuracy: &[f64], completeness: &[f64]) -> CloudMetrics {
    let acc = DistanceStats::of(accuracy);
    let comp = DistanceStats::of(completeness);
    let fscores = F_THRESHOLDS
        .iter()
        .map(|&tau| {
            let precision = fraction_within(accuracy, tau);
            let recall = fraction_within(completeness, tau);
            // No point within τ either way: F is 0 (nothing matched), not undefined.
            let fscore = if precision + recall > 0.0 {
                2.0 * precision * recall / (precision + recall)
            } else {
                0.0
            };
            FScore {
                tau,
                precision,
                recall,
                fscore,
            }
        })
        .collect();
    CloudMetrics {
        accuracy: acc,
        completeness: comp,
        chamfer_l1: acc.mean + comp.mean,
        fscores,
    }
}

/// Directed nearest-neighbour distances both ways, then the metrics. `None` when either cloud
/// is empty or holds a non-finite coordinate.
pub fn cloud_metrics(
    pred: &[[f64; 3]],
    gt: &[[f64; 3]],
) -> Option<(CloudMetrics, Vec<f64>, Vec<f64>)> {
    let gt_index = NnIndex::new(gt)?;
    let pred_index = NnIndex::new(pred)?;
    let (acc, comp) = rayon::join(|| gt_index.distances(pred), || pred_index.distances(gt));
    Some((from_distances(&acc, &comp), acc, comp))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_example() {
        // pred: 0, 1, 10 on the x axis; gt: 0, 3.
        let pred = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [10.0, 0.0, 0.0]];
        let gt = [[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]];
        let (m, acc, comp) = cloud_metrics(&pred, &gt).unwrap();
        assert_eq!(acc, vec![0.0, 1.0, 7.0]);
        assert_eq!(comp, vec![0.0, 2.0]);
        assert!((m.accuracy.mean - 8.0 / 3.0).abs() < 1e-12);
        assert_eq!(m.accuracy.median, 1.0);
        assert!((m.accuracy.rmse - (50.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert!((m.accuracy.p90 - 5.8).abs() < 1e-12);
        assert_eq!(m.completeness.mean, 1.0);
        assert!((m.chamfer_l1 - (8.0 / 3.0 + 1.0)).abs() < 1e-12);
        let f1 = m.fscores.iter().find(|f| f.tau == 1.0).unwrap();
        assert!((f1.precision - 2.0 / 3.0).abs() < 1e-12 && f1.recall == 0.5);
        assert!((f1.fscore - 2.0 * (2.0 / 3.0) * 0.5 / (2.0 / 3.0 + 0.5)).abs() < 1e-12);
        let f5 = m.fscores.iter().find(|f| f.tau == 5.0).unwrap();
        assert_eq!(f5.recall, 1.0);
        assert!(cloud_metrics(&pred, &[]).is_none());
    }

    #[test]
    fn far_apart_clouds_have_zero_fscore() {
        let m = from_distances(&[100.0], &[100.0]);
        assert!(m.fscores.iter().all(|f| f.fscore == 0.0));
    }
}
