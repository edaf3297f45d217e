//! The closed-form estimators of SPEC-SLRF §6. Each maps `src` onto `dst` and says whether the
//! result is trustworthy; none iterates, so every result is deterministic given the seed.
//! - GA-Sim: scale (median distance ratio over random pairs), yaw (2-D Procrustes), 3-D
//!   translation (per-axis median). Roll and pitch are never touched.
//! - GA-Rigid: yaw (2-D Kabsch on centred XY) and per-axis median translation, unit scale.
//! - Sim(3) / rigid: Umeyama with / without scale (the baselines).

use geoff3d_core::rng::Rng;
use geoff3d_core::rotation::rot_z;
use geoff3d_core::sim3::umeyama;
use geoff3d_core::stats::median;
use geoff3d_core::{GaSim, Sim3, Vec3};
use rand::Rng as _;
use serde::{Deserialize, Serialize};

/// Which estimator an alignment step uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Estimator {
    /// Scale + yaw + translation (gravity preserving).
    GaSim,
    /// Yaw + translation (gravity preserving, unit scale).
    GaRigid,
    /// Umeyama with scale.
    Sim3,
    /// Umeyama without scale.
    Rigid,
    /// Leave the chunk as predicted.
    None,
}

/// An estimated transform with its validity flag and the number of correspondences used.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    pub estimator: Estimator,
    pub transform: Sim3,
    pub valid: bool,
    pub n_correspondences: usize,
}

impl Estimate {
    fn identity(estimator: Estimator, n: usize, valid: bool) -> Self {
        Estimate {
            estimator,
            transform: Sim3::identity(),
            valid,
            n_correspondences: n,
        }
    }
}

/// Largest number of random view pairs GA-Sim's scale looks at.
pub const SCALE_PAIRS: usize = 20_000;

/// Median of ‖dst_i − dst_j‖ / ‖src_i − src_j‖ over up to `max_pairs` random pairs (with
/// replacement, i ≠ j); all pairs are enumerated when there are fewer than that.
pub fn median_distance_ratio(
    src: &[Vec3],
    dst: &[Vec3],
    rng: &mut Rng,
    max_pairs: usize,
) -> Option<f64> {
    let n = src.len();
    if n < 2 {
        return None;
    }
    let ratio = |i: usize, j: usize| -> Option<f64> {
        let ds = (src[i] - src[j]).norm();
        let dd = (dst[i] - dst[j]).norm();
        (ds > 1e-8 && dd > 0.0 && dd.is_finite()).then(|| dd / ds)
    };
    let all_pairs = n * (n - 1) / 2;
    let ratios: Vec<f64> = if all_pairs <= max_pairs {
        (0..n)
            .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
            .filter_map(|(i, j)| ratio(i, j))
            .collect()
    } else {
        (0..max_pairs)
            .filter_map(|_| {
                let (i, j) = (rng.gen_range(0..n), rng.gen_range(0..n));
                (i != j).then(|| ratio(i, j)).flatten()
            })
            .collect()
    };
    median(&ratios)
}

/// θ maximising the alignment of centred XY of `src` onto `dst`:
/// atan2(Σ(xₛy_d − yₛx_d), Σ(xₛx_d + yₛy_d)). `None` for degenerate inputs.
pub fn procrustes_yaw(src: &[Vec3], dst: &[Vec3]) -> Option<f64> {
    if src.len() < 2 {
        return None;
    }
    let n = src.len() as f64;
    let ms = src.iter().sum::<Vec3>() / n;
    let md = dst.iter().sum::<Vec3>() / n;
    let (mut cross, mut dot, mut es, mut ed) = (0.0, 0.0, 0.0, 0.0);
    for (a, b) in src.iter().zip(dst) {
        let (xs, ys) = (a.x - ms.x, a.y - ms.y);
        let (xd, yd) = (b.x - md.x, b.y - md.y);
        cross += xs * yd - ys * xd;
        dot += xs * xd + ys * yd;
        es += xs * xs + ys * ys;
        ed += xd * xd + yd * yd;
    }
    (es > 1e-12 && ed > 1e-12 && (cross != 0.0 || dot != 0.0)).then(|| cross.atan2(dot))
}

/// Per-axis median of `dst − s·R_z(yaw)·src`.
fn median_translation(src: &[Vec3], dst: &[Vec3], s: f64, yaw: f64) -> Option<Vec3> {
    let rz = rot_z(yaw);
    let d: Vec<Vec3> = src.iter().zip(dst).map(|(a, b)| b - s * (rz * a)).collect();
    let axis = |k: usize| median(&d.iter().map(|v| v[k]).collect::<Vec<_>>());
    Some(Vec3::new(axis(0)?, axis(1)?, axis(2)?))
}

fn finite_pairs(src: &[Vec3], dst: &[Vec3]) -> (Vec<Vec3>, Vec<Vec3>) {
    src.iter()
        .zip(dst)
        .filter(|(a, b)| a.iter().chain(b.iter()).all(|x| x.is_finite()))
        .map(|(a, b)| (*a, *b))
        .unzip()
}

/// GA-Sim of SPEC-SLRF §6: one pair gives a translation only; none gives an invalid identity.
pub fn ga_sim(src: &[Vec3], dst: &[Vec3], rng: &mut Rng, max_pairs: usize) -> Estimate {
    let (src, dst) = finite_pairs(src, dst);
    let n = src.len();
    match n {
        0 => Estimate::identity(Estimator::GaSim, 0, false),
        1 => Estimate {
            estimator: Estimator::GaSim,
            transform: GaSim::new(1.0, 0.0, dst[0] - src[0]).to_sim3(),
            valid: true,
            n_correspondences: 1,
        },
        _ => {
            let s = median_distance_ratio(&src, &dst, rng, max_pairs);
            let scaled: Vec<Vec3> = src.iter().map(|p| s.unwrap_or(1.0) * p).collect();
            let yaw = procrustes_yaw(&scaled, &dst);
            let (s_val, yaw_val) = (s.unwrap_or(1.0), yaw.unwrap_or(0.0));
            match median_translation(&src, &dst, s_val, yaw_val) {
                Some(t) => Estimate {
                    estimator: Estimator::GaSim,
                    transform: GaSim::new(s_val, yaw_val, t).to_sim3(),
                    valid: s.is_some() && yaw.is_some(),
                    n_correspondences: n,
                },
                None => Estimate::identity(Estimator::GaSim, n, false),
            }
        }
    }
}

/// GA-Rigid: yaw by 2-D Kabsch and a per-axis median translation; when either side has no XY
/// spread, a translation only.
pub fn ga_rigid(src: &[Vec3], dst: &[Vec3]) -> Estimate {
    let (src, dst) = finite_pairs(src, dst);
    let n = src.len();
    if n == 0 {
        return Estimate::identity(Estimator::GaRigid, 0, false);
    }
    let yaw = procrustes_yaw(&src, &dst).unwrap_or(0.0);
    match median_translation(&src, &dst, 1.0, yaw) {
        Some(t) => Estimate {
            estimator: Estimator::GaRigid,
            transform: GaSim::rigid(yaw, t).to_sim3(),
            valid: true,
            n_correspondences: n,
        },
        None => Estimate::identity(Estimator::GaRigid, n, false),
    }
}

/// Umeyama with (`Sim3`) or without (`Rigid`) scale; needs ≥ 3 non-collinear pairs.
pub fn umeyama_estimate(src: &[Vec3], dst: &[Vec3], with_scale: bool) -> Estimate {
    let (src, dst) = finite_pairs(src, dst);
    let estimator = if with_scale {
        Estimator::Sim3
    } else {
        Estimator::Rigid
    };
    match umeyama(&src, &dst, with_scale) {
        Some(t) => Estimate {
            estimator,
            transform: t,
            valid: true,
            n_correspondences: src.len(),
        },
        None => Estimate::identity(estimator, src.len(), false),
    }
}

/// Run `estimator` on the pairs.
pub fn estimate(estimator: Estimator, src: &[Vec3], dst: &[Vec3], rng: &mut Rng) -> Estimate {
    match estimator {
        Estimator::GaSim => ga_sim(src, dst, rng, SCALE_PAIRS),
        Estimator::GaRigid => ga_rigid(src, dst),
        Estimator::Sim3 => umeyama_estimate(src, dst, true),
        Estimator::Rigid => umeyama_estimate(src, dst, false),
        Estimator::None => Estimate::identity(Estimator::None, src.len(), true),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geoff3d_core::rng::{rng_for, Stage};
    use geoff3d_core::rotation::{rot_x, rotation_angle_between};

    fn cloud(n: usize) -> Vec<Vec3> {
        (0..n)
            .map(|i| {
                let t = i as f64;
                Vec3::new(
                    (t * 0.37).sin() * 80.0,
                    (t * 0.11).cos() * 60.0 + t,
                    (t * 0.5).sin() * 3.0,
                )
            })
            .collect()
    }

    #[test]
    fn ga_sim_recovers_a_gravity_preserving_similarity() {
        let truth = GaSim::new(1.7, 0.4, Vec3::new(10.0, -20.0, 5.0));
        let src = cloud(50);
        let dst: Vec<Vec3> = src.iter().map(|p| truth.apply(p)).collect();
        let mut rng = rng_for(1, Stage::LeafAlign, 0);
        let e = ga_sim(&src, &dst, &mut rng, SCALE_PAIRS);
        assert!(e.valid);
        for (a, b) in src.iter().zip(&dst) {
            assert!((e.transform.apply(a) - b).norm() < 1e-9);
        }
    }

    #[test]
    fn ga_sim_never_tilts_even_when_the_source_is_tilted() {
        let src = cloud(40);
        let tilt = rot_x(0.05);
        let dst: Vec<Vec3> = src.iter().map(|p| tilt * p).collect();
        let mut rng = rng_for(1, Stage::LeafAlign, 0);
        let e = ga_sim(&src, &dst, &mut rng, SCALE_PAIRS);
        assert!((e.transform.r * Vec3::z() - Vec3::z()).norm() < 1e-12);
        // Umeyama follows the tilt instead.
        let u = umeyama_estimate(&src, &dst, true);
        assert!((rotation_angle_between(&u.transform.r, &tilt)).abs() < 1e-9);
    }

    #[test]
    fn degenerate_inputs_are_flagged() {
        let mut rng = rng_for(1, Stage::LeafAlign, 0);
        assert!(!ga_sim(&[], &[], &mut rng, 10).valid);
        let one = ga_sim(&[Vec3::zeros()], &[Vec3::new(1.0, 2.0, 3.0)], &mut rng, 10);
        assert!(one.valid && (one.transform.t - Vec3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
        assert!(!umeyama_estimate(&cloud(2), &cloud(2), true).valid);
        let nan = [Vec3::new(f64::NAN, 0.0, 0.0)];
        assert!(!ga_rigid(&nan, &nan).valid);
    }

    #[test]
    fn ga_rigid_recovers_yaw_and_translation() {
        let truth = GaSim::rigid(-2.5, Vec3::new(3.0, 4.0, -1.0));
        let src = cloud(30);
        let dst: Vec<Vec3> = src.iter().map(|p| truth.apply(p)).collect();
        let e = ga_rigid(&src, &dst);
        assert!(e.valid && (e.transform.s - 1.0).abs() < 1e-15);
        for (a, b) in src.iter().zip(&dst) {
            assert!((e.transform.apply(a) - b).norm() < 1e-9);
        }
    }
}
