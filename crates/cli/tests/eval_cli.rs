//! `geoff3d eval` end to end on small files: both command-line forms, the JSON it writes and
//! its errors on bad input.

mod common;

use common::*;

use geoff3d_core::rotation::c2w_from_yaw_pitch_roll_deg;
use geoff3d_core::{Pinhole, Se3, Vec3};
use geoff3d_io::cameras_json::{write_cameras_json, CameraRecord, CamerasJson};
use geoff3d_io::cams::write_cam;
use geoff3d_io::ply::{write_ply, CoordPrecision, PointCloud};
use geoff3d_io::scene::Frame;
use std::path::Path;

fn surface(n: usize, dz: f64) -> PointCloud {
    PointCloud::from_points(
        (0..n * n)
            .map(|i| {
                let (x, y) = ((i % n) as f64 * 0.5, (i / n) as f64 * 0.5);
                [x, y, (x / 3.0).sin() + (y / 4.0).cos() + dz]
            })
            .collect(),
    )
}

fn cameras() -> Vec<(String, Se3)> {
    (0..8)
        .map(|i| {
            let c2w = Se3::new(
                c2w_from_yaw_pitch_roll_deg(0.0, -90.0, 0.0),
                Vec3::new(3.0 * i as f64, (i % 3) as f64 * 4.0, 30.0),
            );
            (format!("{i:05}.png"), c2w)
        })
        .collect()
}

/// A run directory (points 0.2 m above the GT, exact cameras) and a GT scene.
fn make(dir: &Path) {
    let k = Pinhole::new(300.0, 300.0, 259.0, 196.0, 518, 392);
    let out = dir.join("run");
    std::fs::create_dir_all(&out).unwrap();
    write_ply(
        &out.join("points.ply"),
        &surface(60, 0.2),
        CoordPrecision::Float,
    )
    .unwrap();
    let records = cameras()
        .iter()
        .map(|(n, c)| CameraRecord::new(n.clone(), c, &k, Some(0)))
        .collect();
    write_cameras_json(
        &out.join("cameras.json"),
        &CamerasJson {
            frame: Frame::Local,
            cameras: records,
        },
    )
    .unwrap();
    let scene = dir.join("scene");
    std::fs::create_dir_all(scene.join("cams")).unwrap();
    for (n, c) in cameras() {
        write_cam(&scene.join("cams").join(format!("{}.txt", &n[..5])), &c, &k).unwrap();
    }
    write_ply(
        &scene.join("gt_points.ply"),
        &surface(60, 0.0),
        CoordPrecision::Double,
    )
    .unwrap();
}

fn metrics(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn outdir_form_writes_flat_numeric_metrics() {
    let dir = tempfile::tempdir().unwrap();
    make(dir.path());
    let st = geoff3d()
        .args(["eval", "--align", "none"])
        .arg(dir.path().join("run"))
        .arg("--gt")
        .arg(dir.path().join("scene"))
        .output()
        .unwrap();
    ok(&st);
    assert!(String::from_utf8_lossy(&st.stdout).contains("accuracy_mean"));
    let m = metrics(&dir.path().join("run/metrics.json"));
    // Same grid 0.2 m higher: every distance is at most 0.2 m.
    let acc = m["accuracy_mean"].as_f64().unwrap();
    assert!(acc > 0.1 && acc <= 0.2 + 1e-6, "{acc}");
    assert_eq!(m["fscore_0.5"].as_f64().unwrap(), 1.0);
    assert_eq!(m["n_cameras_matched"].as_f64().unwrap(), 8.0);
    assert!(m["ate_rmse"].as_f64().unwrap() < 1e-6);
    assert!(m["gde_mean_deg"].as_f64().unwrap() < 1e-6);
    assert!(m["seam_3d"].is_null());
    assert_eq!(m["align_mode"], "none");
    assert!(m["icp"].is_null() && m["icp_iterations"].is_null());
    for (k, v) in m.as_object().unwrap() {
        assert!(
            v.is_number()
                || v.is_null()
                || ["align_mode", "icp", "seeds", "notes"].contains(&k.as_str()),
            "{k}: {v}"
        );
    }
}

/// `geoff3d eval` in the explicit form with `--align paper` and the extra arguments.
fn eval_paper(dir: &Path, extra: &[&str]) -> std::process::Output {
    geoff3d()
        .arg("eval")
        .arg("--pred-points")
        .arg(dir.join("run/points.ply"))
        .arg("--gt-points")
        .arg(dir.join("scene/gt_points.ply"))
        .arg("--pred-cameras")
        .arg(dir.join("run/cameras.json"))
        .arg("--gt-cameras")
        .arg(dir.join("scene"))
        .arg("--out")
        .arg(dir.join("m.json"))
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn explicit_form_with_paper_alignment_removes_the_offset() {
    let dir = tempfile::tempdir().unwrap();
    make(dir.path());
    let out = dir.path().join("m.json");
    // The default ICP schedule converges, and says so.
    let st = eval_paper(dir.path(), &[]);
    ok(&st);
    assert!(String::from_utf8_lossy(&st.stdout).contains("icp_converged"));
    let m = metrics(&out);
    assert_eq!(m["align_mode"], "paper");
    assert!(
        m["accuracy_median"].as_f64().unwrap() < 0.05,
        "{}",
        m["accuracy_median"]
    );
    let icp = &m["icp"];
    assert_eq!(icp["schedule"], "converge");
    assert_eq!(icp["method"], "point-to-plane");
    assert_eq!(icp["converged"], true, "{icp}");
    let n = icp["iterations"].as_u64().unwrap();
    assert!(
        n >= 1 && n < icp["max_iterations"].as_u64().unwrap(),
        "{icp}"
    );
    assert_eq!(m["icp_iterations"].as_f64(), Some(n as f64));
    // The paper's schedule: exactly 8 point-to-point iterations.
    ok(&eval_paper(dir.path(), &["--icp-iterations", "paper"]));
    let m = metrics(&out);
    assert_eq!(m["icp_iterations"].as_f64().unwrap(), 8.0);
    assert_eq!(m["icp"]["schedule"], "8");
    assert_eq!(m["icp"]["method"], "point-to-point");
    assert!(
        m["accuracy_median"].as_f64().unwrap() < 0.05,
        "{}",
        m["accuracy_median"]
    );
    // A schedule that is neither is refused by name.
    let st = eval_paper(dir.path(), &["--icp-iterations", "0"]);
    assert!(!st.status.success());
    assert!(String::from_utf8_lossy(&st.stderr).contains("converge"));
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    make(dir.path());
    let empty = dir.path().join("empty.ply");
    write_ply(&empty, &PointCloud::default(), CoordPrecision::Float).unwrap();
    let nan = dir.path().join("nan.ply");
    write_ply(
        &nan,
        &PointCloud::from_points(vec![[f64::NAN, 0.0, 0.0]]),
        CoordPrecision::Float,
    )
    .unwrap();
    let gt = dir.path().join("scene/gt_points.ply");
    for pred in [&empty, &nan, &dir.path().join("missing.ply")] {
        let st = geoff3d()
            .arg("eval")
            .arg("--pred-points")
            .arg(pred)
            .arg("--gt-points")
            .arg(&gt)
            .arg("--out")
            .arg(dir.path().join("x.json"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&st.stderr);
        assert_eq!(st.status.code(), Some(1), "{err}");
        assert!(
            err.starts_with("error:") && !err.contains("panicked"),
            "{err}"
        );
    }
    // Cameras that match nobody: a note, not a failure, except when they are needed.
    let other = dir.path().join("other.json");
    let k = Pinhole::new(300.0, 300.0, 259.0, 196.0, 518, 392);
    let records = cameras()
        .iter()
        .map(|(n, c)| CameraRecord::new(format!("x{n}"), c, &k, None))
        .collect();
    write_cameras_json(
        &other,
        &CamerasJson {
            frame: Frame::Local,
            cameras: records,
        },
    )
    .unwrap();
    let run = |align: &str| {
        geoff3d()
            .args(["eval", "--align", align, "--pred-points"])
            .arg(dir.path().join("run/points.ply"))
            .arg("--gt-points")
            .arg(&gt)
            .arg("--pred-cameras")
            .arg(&other)
            .arg("--gt-cameras")
            .arg(dir.path().join("scene"))
            .arg("--out")
            .arg(dir.path().join("o.json"))
            .output()
            .unwrap()
    };
    let st = run("none");
    assert!(st.status.success());
    let m = metrics(&dir.path().join("o.json"));
    assert!(m["ate_rmse"].is_null());
    assert!(m["notes"]
        .as_array()
        .unwrap()
        .iter()
        .any(|n| n.as_str().unwrap().contains("matched")));
    let st = run("cameras");
    assert!(!st.status.success() && String::from_utf8_lossy(&st.stderr).contains("cameras"));
}
