//! Conformance against reference tools, on fixtures they produced once (see
//! `scripts/eval_make_fixtures.py`): Open3D's `compute_point_cloud_distance` + numpy for the
//! point metrics, `evo_ape --align --correct_scale` for the ATE.

use geoff3d_core::{Mat3, Se3, Vec3};
use geoff3d_eval::cloud_metrics::cloud_metrics;
use geoff3d_eval::evaluate::{evaluate, EvalInput, EvalOptions};
use geoff3d_eval::pose_metrics::{camera_sim3, match_cameras, pose_metrics, NamedPose};
use geoff3d_eval::AlignMode;
use geoff3d_io::ply::read_ply;
use std::path::PathBuf;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures")).join(name)
}

fn reference(name: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(fixture(name)).unwrap()).unwrap()
}

fn close(ours: f64, theirs: f64, rel: f64, what: &str) {
    let err = (ours - theirs).abs() / theirs.abs().max(1e-12);
    assert!(
        err <= rel,
        "{what}: ours {ours} vs reference {theirs} (relative {err:e})"
    );
}

#[test]
fn point_metrics_match_open3d() {
    let pred = read_ply(&fixture("pc_pred.ply")).unwrap();
    let gt = read_ply(&fixture("pc_gt.ply")).unwrap();
    let r = reference("pc_reference.json");
    assert_eq!(pred.len() as u64, r["n_pred"].as_u64().unwrap());
    assert_eq!(gt.len() as u64, r["n_gt"].as_u64().unwrap());
    // Both readers see the same numbers in the files (ASCII and binary, written by Open3D).
    let first = |k: &str| -> Vec<f64> {
        r[k].as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    assert_eq!(pred.points[0].to_vec(), first("first_pred_point"));
    assert_eq!(gt.points[0].to_vec(), first("first_gt_point"));
    assert!(gt.colors.is_some() && pred.normals.is_some());

    let (m, _, _) = cloud_metrics(&pred.points, &gt.points).unwrap();
    let checks = [
        ("accuracy_mean", m.accuracy.mean),
        ("accuracy_median", m.accuracy.median),
        ("accuracy_rmse", m.accuracy.rmse),
        ("accuracy_p90", m.accuracy.p90),
        ("completeness_mean", m.completeness.mean),
        ("completeness_median", m.completeness.median),
        ("completeness_rmse", m.completeness.rmse),
        ("completeness_p90", m.completeness.p90),
        ("chamfer_l1", m.chamfer_l1),
    ];
    for (k, ours) in checks {
        close(ours, r[k].as_f64().unwrap(), 1e-4, k);
    }
    for f in &m.fscores {
        let key = format!("{}", f.tau);
        close(
            f.precision,
            r[format!("precision_{key}").as_str()].as_f64().unwrap(),
            1e-4,
            "precision",
        );
        close(
            f.recall,
            r[format!("recall_{key}").as_str()].as_f64().unwrap(),
            1e-4,
            "recall",
        );
        close(
            f.fscore,
            r[format!("fscore_{key}").as_str()].as_f64().unwrap(),
            1e-4,
            "fscore",
        );
    }

    // The whole pipeline without alignment gives the same numbers under the spec's key names.
    let input = EvalInput {
        pred_points: pred.points,
        gt_points: gt.points,
        ..Default::default()
    };
    let report = evaluate(
        input,
        &EvalOptions {
            align: AlignMode::None,
            ..Default::default()
        },
    )
    .unwrap();
    for k in [
        "accuracy_mean",
        "completeness_p90",
        "fscore_1",
        "fscore_5",
        "fscore_0.5",
        "recall_2",
        "chamfer_l1",
    ] {
        close(report.get(k).unwrap(), r[k].as_f64().unwrap(), 1e-4, k);
    }
}

/// Camera-to-world poses of a TUM trajectory (`t x y z qx qy qz qw`), named by line number.
fn read_tum(name: &str) -> Vec<NamedPose> {
    std::fs::read_to_string(fixture(name))
        .unwrap()
        .lines()
        .enumerate()
        .map(|(i, line)| {
            let v: Vec<f64> = line
                .split_whitespace()
                .map(|t| t.parse().unwrap())
                .collect();
            let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                v[7], v[4], v[5], v[6],
            ));
            let r: Mat3 = q.to_rotation_matrix().into_inner();
            NamedPose {
                name: format!("{i:04}.png"),
                c2w: Se3::new(r, Vec3::new(v[1], v[2], v[3])),
            }
        })
        .collect()
}

#[test]
fn ate_matches_evo_ape_with_scale_correction() {
    let gt = read_tum("traj_gt.tum");
    let pred = read_tum("traj_pred.tum");
    let m = match_cameras(&pred, &gt);
    assert_eq!(m.pairs.len(), 40);
    let sim = camera_sim3(&m.pairs).unwrap();
    let p = pose_metrics(&m.pairs, &sim);
    let r = reference("traj_reference.json");
    close(p.ate_rmse, r["rmse"].as_f64().unwrap(), 1e-6, "ate_rmse");
    close(p.ate_mean, r["mean"].as_f64().unwrap(), 1e-6, "ate_mean");
    close(
        p.ate_median,
        r["median"].as_f64().unwrap(),
        1e-6,
        "ate_median",
    );
    close(p.ate_max, r["max"].as_f64().unwrap(), 1e-6, "ate_max");
    // The fixture's predicted rotations are exact copies through the similarity's rotation.
    assert!(p.rot_err_mean_deg < 0.5, "{}", p.rot_err_mean_deg);
}
