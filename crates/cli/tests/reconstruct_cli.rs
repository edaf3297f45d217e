//! `geoff3d reconstruct` and `geoff3d demo` as a user runs them: outputs, misuse, a run
//! killed with SIGKILL and resumed, the network path with the tiny fixture weights.

mod common;

use common::*;

use std::path::Path;
use std::process::Output;
use std::time::{Duration, Instant};

fn synth(dir: &Path, views: usize, w: u32, h: u32) {
    ok(&geoff3d()
        .args([
            "synth",
            "--preset",
            "block",
            "--seed",
            "4",
            "--views",
            &views.to_string(),
        ])
        .args([
            "--width",
            &w.to_string(),
            "--height",
            &h.to_string(),
            "--out",
        ])
        .arg(dir)
        .output()
        .unwrap());
}

fn reconstruct(scene: &Path, out: &Path, extra: &[&str]) -> Output {
    geoff3d()
        .arg("reconstruct")
        .arg(scene)
        .arg("--out")
        .arg(out)
        .args(["--max-views", "10", "--perturb", "paper", "--seed", "3"])
        .args(extra)
        .output()
        .unwrap()
}

const OUTPUTS: [&str; 10] = [
    "points.ply",
    "points.laz",
    "points.copc.laz",
    "dsm.tif",
    "orthophoto.tif",
    "cameras.json",
    "plan.json",
    "sparse/0/cameras.txt",
    "sparse/0/images.txt",
    "sparse/0/points3D.txt",
];

#[test]
fn killed_run_resumes_to_identical_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    synth(&scene, 120, 128, 96);
    let reference = dir.path().join("reference");
    let stdout = ok(&reconstruct(&scene, &reference, &[]));
    assert!(stdout.contains("0 failed"), "{stdout}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(reference.join("report.json")).unwrap())
            .unwrap();
    let n_chunks = report["counts"]["chunks"].as_u64().unwrap() as usize;
    assert!(n_chunks >= 8, "{n_chunks} chunks");

    // Kill a second run with SIGKILL as soon as its first chunk artifact is on disk.
    let killed = dir.path().join("killed");
    let mut child = geoff3d()
        .arg("reconstruct")
        .arg(&scene)
        .arg("--out")
        .arg(&killed)
        .args(["--max-views", "10", "--perturb", "paper", "--seed", "3"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let artifacts = |d: &Path| -> usize {
        std::fs::read_dir(d.join("chunks"))
            .map(|e| {
                e.filter_map(|e| e.ok())
                    .filter(|e| e.file_name().to_string_lossy().ends_with(".safetensors"))
                    .count()
            })
            .unwrap_or(0)
    };
    let t0 = Instant::now();
    while artifacts(&killed) == 0 && t0.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap(); // SIGKILL on Unix
    child.wait().unwrap();
    let survived = artifacts(&killed);
    assert!(
        survived >= 1 && survived < n_chunks,
        "kill came too late: {survived} of {n_chunks} chunks"
    );
    assert!(!killed.join("report.json").exists());

    // Without --resume the directory is refused; with it the run completes.
    let refused = reconstruct(&scene, &killed, &[]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--resume"));
    ok(&reconstruct(&scene, &killed, &["--resume"]));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(killed.join("report.json")).unwrap())
            .unwrap();
    // At most the chunk in flight was lost.
    assert_eq!(
        report["counts"]["chunks_resumed"].as_u64().unwrap() as usize,
        survived
    );
    for f in OUTPUTS {
        let a = std::fs::read(reference.join(f)).unwrap();
        let b = std::fs::read(killed.join(f)).unwrap();
        assert!(
            a == b,
            "{f} differs between the uninterrupted and the resumed run"
        );
    }
}

#[test]
fn misuse_gets_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    // Real images have no ground truth: the simulated predictor cannot run on them.
    let out = reconstruct(
        &shared().join("data/mirafiori/images"),
        &dir.path().join("o"),
        &[],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("ground truth") && err.contains("--weights"),
        "{err}"
    );
    // A network predictor without weights.
    let scene = dir.path().join("scene");
    synth(&scene, 20, 64, 48);
    let out = reconstruct(&scene, &dir.path().join("o2"), &["--predictor", "geoff3d"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("needs --weights"));
    let out = reconstruct(&scene, &dir.path().join("o3"), &["--predictor", "nope"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown predictor"));
    let out = reconstruct(&scene, &dir.path().join("o4"), &["--voxel", "0"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("--voxel"));
}

#[test]
fn network_predictor_runs_end_to_end_with_tiny_weights() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    synth(&scene, 16, 112, 84);
    // One picture lost: its file reads, but every pixel is the same grey.
    let mut images: Vec<_> = std::fs::read_dir(scene.join("images"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    images.sort();
    image::RgbImage::from_pixel(112, 84, image::Rgb([128, 128, 128]))
        .save(&images[5])
        .unwrap();
    let lost = images[5].file_name().unwrap().to_string_lossy().to_string();
    let fixture = shared().join("fixtures/model/geoff3d_tiny");
    let out = dir.path().join("rec");
    let stdout = ok(&geoff3d()
        .arg("reconstruct")
        .arg(&scene)
        .arg("--out")
        .arg(&out)
        .args([
            "--predictor",
            "geoff3d",
            "--max-views",
            "10",
            "--max-side",
            "112",
            "--voxel",
            "auto",
        ])
        .arg("--weights")
        .arg(fixture.join("weights.safetensors"))
        .arg("--model-config")
        .arg(fixture.join("config.json"))
        .output()
        .unwrap());
    assert!(
        stdout.contains("predictor geoff3d (network)") && stdout.contains("0 failed"),
        "{stdout}"
    );
    let cams: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("cameras.json")).unwrap()).unwrap();
    // Excluded at decode time, with the reason in the summary.
    assert!(
        stdout.contains(&format!("excluded {lost}: image cannot be used"))
            && stdout.contains("same colour"),
        "{stdout}"
    );
    assert_eq!(cams["cameras"].as_array().unwrap().len(), 15);
    // The same small weights without their config: the error says which flag fits them.
    let out = geoff3d()
        .arg("reconstruct")
        .arg(&scene)
        .arg("--out")
        .arg(dir.path().join("rec2"))
        .args(["--predictor", "geoff3d", "--max-views", "10", "--weights"])
        .arg(fixture.join("weights.safetensors"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--model-config"),
        "{err}"
    );
}

#[test]
fn vggt_runs_end_to_end_with_tiny_weights_and_full_sim3() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    synth(&scene, 16, 112, 84);
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("../model/tests/fixtures/vggt_tiny");
    let run = |out: &Path, extra: &[&str]| {
        geoff3d()
            .arg("reconstruct")
            .arg(&scene)
            .arg("--out")
            .arg(out)
            .args([
                "--predictor",
                "vggt",
                "--max-views",
                "10",
                "--max-side",
                "112",
            ])
            .arg("--weights")
            .arg(fixture.join("weights.safetensors"))
            .args(extra)
            .output()
            .unwrap()
    };
    let out = dir.path().join("rec");
    let config = fixture.join("config.json");
    let stdout = ok(&run(&out, &["--model-config", config.to_str().unwrap()]));
    assert!(
        stdout.contains("predictor vggt (network)") && stdout.contains("0 failed"),
        "{stdout}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    // Full Sim(3) at every level unless --align says otherwise.
    for level in ["leaf", "edge", "global"] {
        assert_eq!(report["settings"][level], "sim3", "{}", report["settings"]);
    }
    let cams: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("cameras.json")).unwrap()).unwrap();
    assert_eq!(cams["cameras"].as_array().unwrap().len(), 16);
    // Without its config the small weights do not fit VGGT-1B, and the error says which flag
    // fits them.
    let failed = run(&dir.path().join("rec2"), &[]);
    let err = String::from_utf8_lossy(&failed.stderr);
    assert!(
        !failed.status.success() && err.contains("--model-config"),
        "{err}"
    );
}

#[test]
fn demo_runs_and_evaluates() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let stdout = ok(&geoff3d()
        .args([
            "demo", "--views", "40", "--width", "96", "--height", "72", "--out",
        ])
        .arg(&out)
        .arg("--images")
        .arg(shared().join("data/mirafiori/images"))
        .output()
        .unwrap());
    assert!(
        stdout.contains("SIMULATED") && stdout.contains("fscore_1") && stdout.contains("33 used"),
        "{stdout}"
    );
    for f in [
        "reconstruction/metrics.json",
        "reconstruction/top_view.png",
        "reconstruction/side_profile.png",
        "real_plan.png",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let m: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("reconstruction/metrics.json")).unwrap(),
    )
    .unwrap();
    assert!(m["fscore_5"].as_f64().unwrap() > 0.9, "{m}");
    assert!(m["seam_3d"].as_f64().unwrap().is_finite());
    // The embedded small GeoFF3D reconstructed the same survey, scored beside it.
    assert!(stdout.contains("trained-small"), "{stdout}");
    let t: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("reconstruction-trained-small/metrics.json")).unwrap(),
    )
    .unwrap();
    assert!(t["chamfer_l1"].as_f64().unwrap().is_finite(), "{t}");
    // A second demo replaces the first; a foreign directory is refused.
    ok(&geoff3d()
        .args([
            "demo", "--views", "20", "--width", "64", "--height", "48", "--images", "none", "--out",
        ])
        .arg(&out)
        .output()
        .unwrap());
    let foreign = dir.path().join("foreign");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("keep.txt"), "x").unwrap();
    let r = geoff3d()
        .args(["demo", "--out"])
        .arg(&foreign)
        .output()
        .unwrap();
    assert!(!r.status.success() && foreign.join("keep.txt").exists());
}

#[test]
fn the_ground_plane_baseline_reconstructs_from_priors_alone() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    synth(&scene, 20, 64, 48);
    let out = dir.path().join("plane");
    let r = reconstruct(&scene, &out, &["--predictor", "ground-plane"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let report = std::fs::read_to_string(out.join("report.json")).unwrap();
    assert!(report.contains("ground-plane"), "{report}");
    let bad = reconstruct(
        &scene,
        &dir.path().join("x"),
        &["--predictor", "ground-plane:high"],
    );
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("expected a height in metres"));
}

#[test]
fn prior_noise_can_be_scaled_and_rotation_priors_dropped() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    synth(&scene, 20, 64, 48);
    let out = dir.path().join("o");
    ok(&reconstruct(
        &scene,
        &out,
        &["--perturb-scale", "2", "--no-rotation-priors"],
    ));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let find = |key: &str| {
        report
            .get(key)
            .or_else(|| report.get("extra").and_then(|e| e.get(key)))
            .unwrap_or_else(|| panic!("no {key} in {report}"))
            .clone()
    };
    let perturbation = find("perturbation");
    assert_eq!(perturbation["settings"]["yaw_clip_deg"], 6.0);
    assert_eq!(perturbation["settings"]["horizontal_sigma_m"], 1.0);
    assert_eq!(find("rotation_priors_dropped")["views"], 20);
    let stderr = |o: &Output| String::from_utf8_lossy(&o.stderr).to_string();
    let zero = reconstruct(&scene, &dir.path().join("z"), &["--perturb-scale", "0"]);
    assert!(
        !zero.status.success() && stderr(&zero).contains("not a factor above zero"),
        "{}",
        stderr(&zero)
    );
    // The scale of a perturbation that is not asked for is a mistake, not a no-op.
    let alone = geoff3d()
        .arg("reconstruct")
        .arg(&scene)
        .arg("--out")
        .arg(dir.path().join("a"))
        .args(["--perturb-scale", "2"])
        .output()
        .unwrap();
    assert!(
        !alone.status.success() && stderr(&alone).contains("--perturb"),
        "{}",
        stderr(&alone)
    );
}

#[test]
fn flags_are_validated_with_messages_that_say_what_is_expected() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    synth(&scene, 20, 64, 48);
    let stderr = |o: &Output| String::from_utf8_lossy(&o.stderr).to_string();
    // Out of range or nonsensical values: refused by the parser, never a panic.
    for (flags, expected) in [
        (vec!["--max-points", "0"], "--max-points"),
        (vec!["--predictor", "simulated:bogus"], "`anchored`, `free`"),
    ] {
        let out = reconstruct(&scene, &dir.path().join("o"), &flags);
        let err = stderr(&out);
        assert!(!out.status.success(), "{flags:?}");
        assert!(
            err.contains(expected) && !err.contains("panicked"),
            "{flags:?}: {err}"
        );
    }
    let plan = |args: &[&str]| {
        geoff3d()
            .arg("plan")
            .arg(shared().join("data/mirafiori/images"))
            .arg("--out")
            .arg(dir.path().join("p.json"))
            .args(args)
            .output()
            .unwrap()
    };
    let out = plan(&["--max-views", "1"]);
    assert!(
        !out.status.success() && stderr(&out).contains("at least 2"),
        "{}",
        stderr(&out)
    );
    for size in ["10", "100000"] {
        let out = plan(&["--plot", "x.png", "--plot-size", size]);
        assert!(
            !out.status.success() && stderr(&out).contains("200..=8000"),
            "{}",
            stderr(&out)
        );
    }
    // Negative numbers as separate arguments.
    ok(&plan(&["--ground-height", "-44"]));
    ok(&plan(&["--origin", "-33.8,151.2,10", "--force-plan"]));
}

#[test]
fn plain_progress_lines_exclusions_and_a_clean_resume_summary() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    synth(&scene, 40, 64, 48);
    std::fs::write(scene.join("images/zz_broken.png"), b"not a png").unwrap();
    let out_dir = dir.path().join("rec");
    let run = |extra: &[&str]| {
        geoff3d()
            .env("GEOFF3D_PROGRESS_SECS", "0")
            .arg("reconstruct")
            .arg(&scene)
            .arg("--out")
            .arg(&out_dir)
            .args(["--max-views", "10"])
            .args(extra)
            .output()
            .unwrap()
    };
    let first = run(&[]);
    let stdout = ok(&first);
    let stderr = String::from_utf8_lossy(&first.stderr);
    // Not a terminal: plain lines per stage, with counts and an ETA.
    for want in [
        "[scanning] started",
        "[inference] started",
        "chunks (",
        "ETA",
        "[inference] done",
        "[export] done",
    ] {
        assert!(stderr.contains(want), "{want:?} missing from:\n{stderr}");
    }
    // The excluded file and its reason are in the summary, not only in report.json.
    assert!(
        stdout.contains("excluded zz_broken.png: cannot read image"),
        "{stdout}"
    );
    // A fully resumed run has no predictor time, and says so without a "-0.0".
    let again = ok(&run(&["--resume"]));
    assert!(
        again.contains("resumed") && !again.contains("-0.0"),
        "{again}"
    );
}
