//! Camera metrics: absolute trajectory error (camera centres), rotation error, relative pose
//! error in acquisition order and the gravity-direction error (GDE).

use geoff3d_core::rotation::rotation_angle_between;
use geoff3d_core::{stats, Se3, Sim3, Vec3};
use geoff3d_io::natural::{natural_cmp, stem};

/// Steps k of the relative pose error: pairs (i, i + k) in acquisition order.
pub const RPE_STEPS: [usize; 3] = [1, 5, 10];

/// A named camera-to-world pose.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedPose {
    pub name: String,
    pub c2w: Se3,
}

/// A predicted camera and its ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraPair {
    pub name: String,
    pub pred: Se3,
    pub gt: Se3,
}

/// Result of matching predicted to GT cameras by file stem.
#[derive(Clone, Debug, Default)]
pub struct Matching {
    /// In acquisition order (natural sort of the predicted names).
    pub pairs: Vec<CameraPair>,
    pub pred_only: Vec<String>,
    pub gt_only: Vec<String>,
    /// Stems that appear more than once on one side (each such camera is left out).
    pub ambiguous: Vec<String>,
}

/// Match by stem (`00012.png` ↔ `00012.txt`); cameras whose stem is not unique on its side are
/// not matched.
pub fn match_cameras(pred: &[NamedPose], gt: &[NamedPose]) -> Matching {
    use std::collections::HashMap;
    fn count(list: &[NamedPose]) -> HashMap<&str, usize> {
        let mut m: HashMap<&str, usize> = HashMap::new();
        for p in list {
            *m.entry(stem(&p.name)).or_default() += 1;
        }
        m
    }
    let (pc, gc) = (count(pred), count(gt));
    let gt_by_stem: HashMap<&str, &NamedPose> = gt.iter().map(|g| (stem(&g.name), g)).collect();
    let mut out = Matching::default();
    for p in pred {
        let s = stem(&p.name);
        if pc[s] > 1 || gc.get(s).copied().unwrap_or(0) > 1 {
            out.ambiguous.push(p.name.clone());
            continue;
        }
        match gt_by_stem.get(s) {
            Some(g) => out.pairs.push(CameraPair {
                name: p.name.clone(),
                pred: p.c2w,
                gt: g.c2w,
            }),
            None => out.pred_only.push(p.name.clone()),
        }
    }
    for g in gt {
        if !pc.contains_key(stem(&g.name)) {
            out.gt_only.push(g.name.clone());
        }
    }
    out.pairs.sort_by(|a, b| natural_cmp(&a.name, &b.name));
    out.ambiguous.sort_by(|a, b| natural_cmp(a, b));
    out.ambiguous.dedup();
    out
}

/// Umeyama Sim(3) with scale of the predicted camera centres onto the GT centres.
pub fn camera_sim3(pairs: &[CameraPair]) -> Option<Sim3> {
    let src: Vec<Vec3> = pairs.iter().map(|p| p.pred.center()).collect();
    let dst: Vec<Vec3> = pairs.iter().map(|p| p.gt.center()).collect();
    geoff3d_core::sim3::umeyama(&src, &dst, true)
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rpe {
    pub k: usize,
    /// Mean translation norm of the relative error (m); NaN when there is no pair.
    pub trans: f64,
    /// Mean rotation angle of the relative error (degrees).
    pub rot_deg: f64,
}

#[derive(Clone, Debug, PartialEq)]
pub struct PoseMetrics {
    pub ate_rmse: f64,
    pub ate_mean: f64,
    pub ate_median: f64,
    pub ate_max: f64,
    pub rot_err_mean_deg: f64,
    pub rot_err_median_deg: f64,
    pub rpe: Vec<Rpe>,
}

/// ATE, rotation error and RPE of the predicted poses mapped through `align`.
pub fn pose_metrics(pairs: &[CameraPair], align: &Sim3) -> PoseMetrics {
    let aligned: Vec<Se3> = pairs.iter().map(|p| align.apply_pose(&p.pred)).collect();
    let ate: Vec<f64> = aligned
        .iter()
        .zip(pairs)
        .map(|(a, p)| (a.center() - p.gt.center()).norm())
        .collect();
    let rot: Vec<f64> = aligned
        .iter()
        .zip(pairs)
        .map(|(a, p)| rotation_angle_between(&p.gt.r, &a.r).to_degrees())
        .collect();
    let nan = f64::NAN;
    let rpe = RPE_STEPS
        .iter()
        .map(|&k| {
            let (mut t, mut r) = (Vec::new(), Vec::new());
            for i in 0..pairs.len().saturating_sub(k) {
                let j = i + k;
                let rel_gt = pairs[i].gt.inverse().compose(&pairs[j].gt);
                let rel_al = aligned[i].inverse().compose(&aligned[j]);
                let e = rel_gt.inverse().compose(&rel_al);
                t.push(e.t.norm());
                r.push(rotation_angle_between(&Se3::identity().r, &e.r).to_degrees());
            }
            Rpe {
                k,
                trans: stats::mean(&t).unwrap_or(nan),
                rot_deg: stats::mean(&r).unwrap_or(nan),
            }
        })
        .collect();
    PoseMetrics {
        ate_rmse: stats::rms(&ate).unwrap_or(nan),
        ate_mean: stats::mean(&ate).unwrap_or(nan),
        ate_median: stats::median(&ate).unwrap_or(nan),
        ate_max: ate.iter().copied().fold(nan, f64::max),
        rot_err_mean_deg: stats::mean(&rot).unwrap_or(nan),
        rot_err_median_deg: stats::median(&rot).unwrap_or(nan),
        rpe,
    }
}

/// The world up direction seen from the camera: `R_c2wᵀ·(0, 0, 1)` (the world is Z-up).
pub fn camera_up(c2w: &Se3) -> Vec3 {
    c2w.r.transpose() * Vec3::z()
}

fn angle_deg(a: &Vec3, b: &Vec3) -> f64 {
    // atan2 of cross and dot is accurate for small angles, where acos of the dot is not.
    a.cross(b).norm().atan2(a.dot(b)).to_degrees()
}

/// Per-camera gravity-direction error (degrees): angle between the predicted and GT camera
/// up vectors, the predicted rotation first mapped through `rotation` (identity = no
/// alignment, the protocol's GDE).
pub fn gde_deg(pairs: &[CameraPair], rotation: &geoff3d_core::Mat3) -> Vec<f64> {
    pairs
        .iter()
        .map(|p| {
            let pred = Se3::new(rotation * p.pred.r, p.pred.t);
            angle_deg(&camera_up(&pred), &camera_up(&p.gt))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use geoff3d_core::rotation::{c2w_from_yaw_pitch_roll_deg, rot_x, rot_z};

    fn pose(yaw: f64, x: f64, y: f64) -> Se3 {
        Se3::new(
            c2w_from_yaw_pitch_roll_deg(yaw, -80.0, 0.0),
            Vec3::new(x, y, 100.0 + 0.1 * x),
        )
    }

    fn named(name: &str, c2w: Se3) -> NamedPose {
        NamedPose {
            name: name.into(),
            c2w,
        }
    }

    #[test]
    fn matching_by_stem_in_natural_order() {
        let p = pose(0.0, 0.0, 0.0);
        let pred = vec![
            named("10.png", p),
            named("2.png", p),
            named("x.png", p),
            named("d.png", p),
            named("d.jpg", p),
        ];
        let gt = vec![
            named("2.txt", p),
            named("10.txt", p),
            named("y.txt", p),
            named("d.txt", p),
        ];
        let m = match_cameras(&pred, &gt);
        assert_eq!(
            m.pairs.iter().map(|p| p.name.as_str()).collect::<Vec<_>>(),
            ["2.png", "10.png"]
        );
        assert_eq!(m.pred_only, ["x.png"]);
        assert_eq!(m.gt_only, ["y.txt"]);
        assert_eq!(m.ambiguous, ["d.jpg", "d.png"]);
    }

    #[test]
    fn a_similar_copy_has_zero_error_after_alignment() {
        let gt: Vec<Se3> = (0..12)
            .map(|i| pose(3.0 * i as f64, 10.0 * i as f64, (i * i) as f64))
            .collect();
        let sim = Sim3::new(0.5, rot_z(0.3) * rot_x(0.05), Vec3::new(4.0, -2.0, 7.0));
        let inv = sim.inverse();
        let pairs: Vec<CameraPair> = gt
            .iter()
            .enumerate()
            .map(|(i, g)| CameraPair {
                name: format!("{i}"),
                pred: inv.apply_pose(g),
                gt: *g,
            })
            .collect();
        let est = camera_sim3(&pairs).unwrap();
        let m = pose_metrics(&pairs, &est);
        assert!(
            m.ate_rmse < 1e-9 && m.ate_max < 1e-9 && m.rot_err_mean_deg < 1e-6,
            "{m:?}"
        );
        assert!(m.rpe.iter().all(|r| r.trans < 1e-9 && r.rot_deg < 1e-6));
        // Without alignment the tilt shows up in GDE: the 0.05 rad roll about x.
        let gde = gde_deg(&pairs, &geoff3d_core::Mat3::identity());
        assert!(
            gde.iter().all(|g| (g - 0.05f64.to_degrees()).abs() < 1e-9),
            "{gde:?}"
        );
        assert!(gde_deg(&pairs, &est.r).iter().all(|g| *g < 1e-6));
    }

    #[test]
    fn rpe_of_one_bad_step() {
        // Straight line of 4 cameras; the prediction moves camera 2 by 1 m along y.
        let gt: Vec<Se3> = (0..4)
            .map(|i| {
                Se3::new(
                    geoff3d_core::Mat3::identity(),
                    Vec3::new(i as f64, 0.0, 0.0),
                )
            })
            .collect();
        let mut pred = gt.clone();
        pred[2].t.y += 1.0;
        let pairs: Vec<CameraPair> = (0..4)
            .map(|i| CameraPair {
                name: format!("{i}"),
                pred: pred[i],
                gt: gt[i],
            })
            .collect();
        let m = pose_metrics(&pairs, &Sim3::identity());
        // Pairs (0,1), (1,2), (2,3): errors 0, 1, 1.
        assert!((m.rpe[0].trans - 2.0 / 3.0).abs() < 1e-12);
        assert!(m.rpe[1].trans.is_nan() && m.rpe[2].trans.is_nan());
        assert!((m.ate_mean - 0.25).abs() < 1e-12 && m.ate_max == 1.0 && m.ate_median == 0.0);
    }
}
