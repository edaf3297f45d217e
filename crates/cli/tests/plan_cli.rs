//! `geoff3d plan` as a user runs it.

mod common;

use common::*;

#[test]
fn plans_the_real_survey_and_writes_json_and_plot() {
    let images = shared().join("data/mirafiori/images");
    let dir = tempfile::tempdir().unwrap();
    let (json, png) = (dir.path().join("plan.json"), dir.path().join("plan.png"));
    let out = geoff3d()
        .arg("plan")
        .arg(&images)
        .arg("--out")
        .arg(&json)
        .arg("--plot")
        .arg(&png)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    ok(&out);
    assert!(stdout.contains("33 used, 0 excluded"), "{stdout}");
    assert!(stdout.contains("XmpCalibration 33"), "{stdout}");
    assert!(stdout.contains("33 nadir"), "{stdout}");
    let plan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for key in [
        "max_views",
        "target_core",
        "pipeline",
        "views",
        "chunks",
        "origin",
    ] {
        assert!(plan.get(key).is_some(), "plan.json lacks {key}");
    }
    assert_eq!(plan["pipeline"], "hierarchical");
    let chunk = &plan["chunks"][0];
    for key in ["id", "key", "order", "core", "seam", "neighbors"] {
        assert!(chunk.get(key).is_some(), "chunk lacks {key}");
    }
    let view = &plan["views"][0];
    for key in ["name", "used", "reason", "center", "footprint"] {
        assert!(view.get(key).is_some(), "view lacks {key}");
    }
    let png_bytes = std::fs::read(&png).unwrap();
    assert_eq!(&png_bytes[1..4], b"PNG");
}

#[test]
fn temporal_pipeline_from_the_command_line() {
    let images = shared().join("data/mirafiori/images");
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("plan.json");
    let out = geoff3d()
        .args(["plan", "--pipeline", "temporal", "--max-views", "12"])
        .arg(&images)
        .arg("--out")
        .arg(&json)
        .output()
        .unwrap();
    ok(&out);
    let plan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(plan["pipeline"], "temporal");
    assert_eq!(plan["max_views"], 12);
}

#[test]
fn bad_input_gives_a_clear_error_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let out = geoff3d()
        .arg("plan")
        .arg(dir.path().join("missing"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("does not exist") && !err.contains("panicked"),
        "{err}"
    );
    // A folder with one unusable file.
    std::fs::write(dir.path().join("broken.jpg"), b"not a jpeg").unwrap();
    let out = geoff3d()
        .arg("plan")
        .arg(dir.path())
        .arg("--out")
        .arg(dir.path().join("p.json"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("usable views") && !err.contains("panicked"),
        "{err}"
    );
}
