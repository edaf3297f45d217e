//! `geoff3d synth` writes a complete simulated scene and refuses bad options with a message.

mod common;

use common::*;

#[test]
fn synth_writes_a_labelled_scene() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("scene");
    let status = geoff3d()
        .args([
            "synth", "--preset", "corridor", "--seed", "4", "--views", "3", "--width", "40",
            "--height", "30", "--pitch", "-70", "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    ok(&status);
    for stem in ["00000", "00001", "00002"] {
        assert!(out.join("images").join(format!("{stem}.png")).is_file());
        assert!(out.join("cams").join(format!("{stem}.txt")).is_file());
        assert!(out.join("depth").join(format!("{stem}.npy")).is_file());
    }
    assert!(!out.join("images").join("00003.png").exists());
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("scene.json")).unwrap()).unwrap();
    assert_eq!(meta["simulated"], true);
    assert_eq!(meta["preset"], "corridor");
    assert_eq!(meta["seed"], 4);
    let cam = geoff3d_io::cams::read_cam(&out.join("cams").join("00001.txt")).unwrap();
    assert_eq!(cam.size, Some((30, 40)));
}

#[test]
fn synth_refuses_bad_options() {
    let dir = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        let o = geoff3d()
            .arg("synth")
            .args(args)
            .arg("--out")
            .arg(dir.path().join("x"))
            .output()
            .unwrap();
        (
            o.status.success(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let (ok, err) = run(&["--preset", "spiral"]);
    assert!(!ok && err.contains("unknown preset"), "{err}");
    let (ok, err) = run(&["--preset", "block", "--pitch", "10"]);
    assert!(!ok && err.contains("--pitch"), "{err}");
    let (ok, err) = run(&["--preset", "block", "--views", "1"]);
    assert!(!ok && err.contains("--views"), "{err}");
}
