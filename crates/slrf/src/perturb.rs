//! Benchmark perturbation of the priors (`--perturb paper`, SPEC-SLRF §0): Gaussian noise on
//! the translation priors (horizontal σ 0.5 m clipped at 2 m radially, vertical σ 0.8 m
//! clipped at 2 m) and on the yaw (σ 1° clipped at 3°), per view from the run seed. It emulates
//! GNSS/IMU error on benchmark scenes whose priors are exact.

use geoff3d_core::rng::{normal, rng_for, Stage};
use geoff3d_core::rotation::rot_z;
use geoff3d_core::Vec3;
use geoff3d_io::Scene;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PerturbMode {
    /// Yaw applied about each camera's own centre (rotation prior only).
    Paper,
    /// As the reference implementation: the yaw also rotates the centre about the world
    /// origin, so the error grows with the distance from the origin.
    PaperReference,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PerturbSettings {
    pub horizontal_sigma_m: f64,
    pub horizontal_clip_m: f64,
    pub vertical_sigma_m: f64,
    pub vertical_clip_m: f64,
    pub yaw_sigma_deg: f64,
    pub yaw_clip_deg: f64,
}

impl Default for PerturbSettings {
    fn default() -> Self {
        PerturbSettings {
            horizontal_sigma_m: 0.5,
            horizontal_clip_m: 2.0,
            vertical_sigma_m: 0.8,
            vertical_clip_m: 2.0,
            yaw_sigma_deg: 1.0,
            yaw_clip_deg: 3.0,
        }
    }
}

impl PerturbSettings {
    /// Every σ and every clip multiplied by `factor` (the prior-robustness study's 2× noise).
    pub fn scaled(self, factor: f64) -> Self {
        PerturbSettings {
            horizontal_sigma_m: self.horizontal_sigma_m * factor,
            horizontal_clip_m: self.horizontal_clip_m * factor,
            vertical_sigma_m: self.vertical_sigma_m * factor,
            vertical_clip_m: self.vertical_clip_m * factor,
            yaw_sigma_deg: self.yaw_sigma_deg * factor,
            yaw_clip_deg: self.yaw_clip_deg * factor,
        }
    }
}

/// Removes the rotation prior of every view (a survey flown without usable IMU attitudes):
/// the planner then assumes nadir cameras of unknown heading and the predictor receives
/// translation priors only. Returns how many views had one.
pub fn drop_rotation_priors(scene: &mut Scene) -> usize {
    scene
        .views
        .iter_mut()
        .filter_map(|v| v.rotation_prior.take())
        .count()
}

/// What the perturbation did (for the report).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PerturbSummary {
    pub mode: PerturbMode,
    pub settings: PerturbSettings,
    pub views: usize,
    pub rms_horizontal_m: f64,
    pub rms_vertical_m: f64,
    pub rms_yaw_deg: f64,
}

/// Perturb the priors of every used view in place.
pub fn perturb_priors(
    scene: &mut Scene,
    mode: PerturbMode,
    s: &PerturbSettings,
    seed: u64,
) -> PerturbSummary {
    let (mut h2, mut v2, mut y2, mut n) = (0.0, 0.0, 0.0, 0usize);
    for (i, view) in scene.views.iter_mut().enumerate() {
        if !view.is_used() {
            continue;
        }
        let mut rng = rng_for(seed, Stage::Perturb, i as u64);
        let mut dh = [
            s.horizontal_sigma_m * normal(&mut rng),
            s.horizontal_sigma_m * normal(&mut rng),
        ];
        let r = (dh[0] * dh[0] + dh[1] * dh[1]).sqrt();
        if r > s.horizontal_clip_m {
            dh = dh.map(|x| x * s.horizontal_clip_m / r);
        }
        let dz =
            (s.vertical_sigma_m * normal(&mut rng)).clamp(-s.vertical_clip_m, s.vertical_clip_m);
        let yaw_deg = (s.yaw_sigma_deg * normal(&mut rng)).clamp(-s.yaw_clip_deg, s.yaw_clip_deg);
        let rz = rot_z(yaw_deg.to_radians());
        if let Some(t) = view.translation_prior.as_mut() {
            if mode == PerturbMode::PaperReference {
                *t = rz * *t;
            }
            *t += Vec3::new(dh[0], dh[1], dz);
        }
        if let Some(r) = view.rotation_prior.as_mut() {
            *r = rz * *r;
        }
        h2 += dh[0] * dh[0] + dh[1] * dh[1];
        v2 += dz * dz;
        y2 += yaw_deg * yaw_deg;
        n += 1;
    }
    let rms = |x: f64| if n > 0 { (x / n as f64).sqrt() } else { 0.0 };
    PerturbSummary {
        mode,
        settings: *s,
        views: n,
        rms_horizontal_m: rms(h2),
        rms_vertical_m: rms(v2),
        rms_yaw_deg: rms(y2),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::grid::grid_scene;

    #[test]
    fn noise_has_the_paper_sizes_and_is_seeded() {
        let base = grid_scene(400, 100.0);
        let mut a = base.clone();
        let sum = perturb_priors(&mut a, PerturbMode::Paper, &PerturbSettings::default(), 5);
        assert_eq!(sum.views, 400);
        // 2-D Gaussian σ 0.5 → RMS radius 0.71; vertical 0.8; yaw 1° (clipping trims a little).
        assert!((sum.rms_horizontal_m - 0.707).abs() < 0.08, "{sum:?}");
        assert!((sum.rms_vertical_m - 0.8).abs() < 0.08, "{sum:?}");
        assert!((sum.rms_yaw_deg - 1.0).abs() < 0.1, "{sum:?}");
        for (p, q) in a.views.iter().zip(&base.views) {
            let d = p.translation_prior.unwrap() - q.translation_prior.unwrap();
            assert!(d.xy().norm() <= 2.0 + 1e-12 && d.z.abs() <= 2.0);
        }
        let mut b = base.clone();
        perturb_priors(&mut b, PerturbMode::Paper, &PerturbSettings::default(), 5);
        assert_eq!(
            a.views
                .iter()
                .map(|v| v.translation_prior)
                .collect::<Vec<_>>(),
            b.views
                .iter()
                .map(|v| v.translation_prior)
                .collect::<Vec<_>>()
        );
    }

    #[test]
    fn doubled_noise_is_the_same_draws_twice_as_large() {
        let base = grid_scene(50, 100.0);
        let (mut a, mut b) = (base.clone(), base.clone());
        let once = PerturbSettings::default();
        perturb_priors(&mut a, PerturbMode::Paper, &once, 3);
        let sum = perturb_priors(&mut b, PerturbMode::Paper, &once.scaled(2.0), 3);
        assert_eq!(sum.settings.yaw_clip_deg, 6.0);
        for ((p, q), o) in a.views.iter().zip(&b.views).zip(&base.views) {
            let da = p.translation_prior.unwrap() - o.translation_prior.unwrap();
            let db = q.translation_prior.unwrap() - o.translation_prior.unwrap();
            assert!((db - 2.0 * da).norm() < 1e-9, "{da:?} {db:?}");
        }
    }

    #[test]
    fn dropping_rotation_priors_keeps_the_translations() {
        let mut scene = grid_scene(20, 100.0);
        let before: Vec<_> = scene.views.iter().map(|v| v.translation_prior).collect();
        let had = scene
            .views
            .iter()
            .filter(|v| v.rotation_prior.is_some())
            .count();
        assert!(had > 0);
        assert_eq!(drop_rotation_priors(&mut scene), had);
        assert!(scene.views.iter().all(|v| v.rotation_prior.is_none()));
        let after: Vec<_> = scene.views.iter().map(|v| v.translation_prior).collect();
        assert_eq!(before, after);
        assert_eq!(drop_rotation_priors(&mut scene), 0);
    }

    #[test]
    fn reference_mode_error_grows_with_distance_from_the_origin() {
        let base = grid_scene(400, 100.0);
        let mut a = base.clone();
        perturb_priors(
            &mut a,
            PerturbMode::PaperReference,
            &PerturbSettings::default(),
            5,
        );
        let far = a
            .views
            .iter()
            .zip(&base.views)
            .map(|(p, q)| (p.translation_prior.unwrap() - q.translation_prior.unwrap()).norm())
            .fold(0.0, f64::max);
        assert!(far > 2.0 * 2f64.sqrt());
    }
}
