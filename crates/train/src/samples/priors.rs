//! The priors a training forward sees (SPEC-TRAIN §3): which views get a translation, rotation,
//! ray or depth prior, the depth sparsification and the stage-2 translation jitter.

use geoff3d_core::rng::{normal, Rng};
use geoff3d_core::Vec3;
use rand::seq::SliceRandom;
use rand::Rng as _;

/// Stage-2 jitter of the translation priors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TranslationJitter {
    /// Probability, per sample, that its priors are jittered.
    pub apply_prob: f64,
    /// Standard deviations (x, y, z) of the per-view noise, in units of the sample's spread.
    pub view_sigma: [f64; 3],
    /// The same for the per-sample bias.
    pub scene_sigma: [f64; 3],
}

/// Probabilities of each prior and the sparsification of the depth prior.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PriorSettings {
    pub translation_prob: f64,
    pub rotation_prob: f64,
    pub ray_prob: f64,
    pub depth_prob: f64,
    /// Probability that the depth priors of a batch are sparsified.
    pub sparse_prob: f64,
    /// Share of each view index's valid depth pixels removed when sparsifying.
    pub sparse_removal: f64,
    pub jitter: Option<TranslationJitter>,
}

impl PriorSettings {
    /// Stage 1: translation prior always, the others with probability 0.5, no jitter.
    pub fn stage1() -> Self {
        Self {
            translation_prob: 1.0,
            rotation_prob: 0.5,
            ray_prob: 0.5,
            depth_prob: 0.5,
            sparse_prob: 0.5,
            sparse_removal: 0.9,
            jitter: None,
        }
    }

    /// Stage 2: translation prior with probability 0.7, jittered in 3 samples of 4.
    pub fn stage2() -> Self {
        Self {
            translation_prob: 0.7,
            jitter: Some(TranslationJitter {
                apply_prob: 0.75,
                view_sigma: [0.03, 0.03, 0.10],
                scene_sigma: [0.01, 0.01, 0.03],
            }),
            ..Self::stage1()
        }
    }
}

/// `_sample_mask` in training mode for (samples × views): all off for p ≤ 0, all on for
/// p ≥ 1, else each on with probability p; with `minimum`, each sample then has at least
/// min(V, 3) views on, switched on among its missing views in random order.
pub fn sample_mask(
    rng: &mut Rng,
    samples: usize,
    views: usize,
    p: f64,
    minimum: bool,
) -> Vec<bool> {
    if p <= 0.0 {
        return vec![false; samples * views];
    }
    if p >= 1.0 {
        return vec![true; samples * views];
    }
    let mut mask: Vec<bool> = (0..samples * views)
        .map(|_| rng.gen::<f64>() <= p)
        .collect();
    if minimum {
        let need = views.min(3);
        for b in 0..samples {
            let row = &mut mask[b * views..(b + 1) * views];
            let mut missing: Vec<usize> = (0..views).filter(|&v| !row[v]).collect();
            missing.shuffle(rng);
            let have = views - missing.len();
            for &v in missing.iter().take(need.saturating_sub(have)) {
                row[v] = true;
            }
        }
    }
    mask
}

/// Removes floor(removal·n) of the n valid pixels of each view index across the batch
/// (depths laid out (B, N, H·W)).
pub fn sparsify(rng: &mut Rng, depths: &mut [f32], samples: usize, views: usize, removal: f64) {
    let px = depths.len() / (samples * views).max(1);
    for v in 0..views {
        let mut valid: Vec<usize> = (0..samples)
            .flat_map(|b| {
                let start = (b * views + v) * px;
                (start..start + px)
                    .filter(|&i| depths[i] > 0.0)
                    .collect::<Vec<_>>()
            })
            .collect();
        let remove = (valid.len() as f64 * removal).floor() as usize;
        valid.shuffle(rng);
        for &i in valid.iter().take(remove) {
            depths[i] = 0.0;
        }
    }
}

/// The jittered translation priors of one sample's camera centres.
pub fn jitter(rng: &mut Rng, centres: &[Vec3], j: &TranslationJitter) -> Vec<Vec3> {
    if rng.gen::<f64>() >= j.apply_prob {
        return centres.to_vec();
    }
    let mean = centres.iter().sum::<Vec3>() / centres.len().max(1) as f64;
    let spread =
        centres.iter().map(|c| (c - mean).norm()).sum::<f64>() / centres.len().max(1) as f64;
    let spread = if spread <= 1e-6 { 1.0 } else { spread };
    let draw = |rng: &mut Rng, sigma: &[f64; 3]| {
        Vec3::new(
            normal(rng) * sigma[0],
            normal(rng) * sigma[1],
            normal(rng) * sigma[2],
        )
    };
    let bias = draw(rng, &j.scene_sigma);
    centres
        .iter()
        .map(|c| c + (draw(rng, &j.view_sigma) + bias) * spread)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn masks_keep_their_minimum_and_sparsification_its_share() {
        let mut rng = Rng::seed_from_u64(1);
        for _ in 0..50 {
            let m = sample_mask(&mut rng, 4, 5, 0.2, true);
            for b in 0..4 {
                assert!(m[b * 5..b * 5 + 5].iter().filter(|&&x| x).count() >= 3);
            }
        }
        assert!(sample_mask(&mut rng, 2, 2, 1.0, true).iter().all(|&x| x));
        let mut depths = vec![1.0f32; 2 * 3 * 10];
        depths[0] = 0.0;
        sparsify(&mut rng, &mut depths, 2, 3, 0.9);
        // View 0 had 19 valid pixels over the batch: 17 removed, 2 left.
        let left: usize = (0..2)
            .map(|b| {
                depths[b * 30..b * 30 + 10]
                    .iter()
                    .filter(|&&d| d > 0.0)
                    .count()
            })
            .sum();
        assert_eq!(left, 2);
    }
}
