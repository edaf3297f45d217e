//! A reconstruction in stages (`geoff3d run prepare|chunk|finish`) gives the same bytes as
//! `geoff3d reconstruct --propagation-order level` in one process, whatever order the chunks of
//! a level run in; a chunk waits for its dependencies, a chunk run twice is kept, a chunk
//! predicted again writes the same artifact, and `finish` refuses an unfinished run. Fused as
//! band tasks (`run align`, `run fuse`, in any order), the outputs are the same bytes again; with
//! the COPC file coded in part tasks (`run copc`) and the orthophoto coloured in part tasks
//! (`run finish --ortho-bands`, `run ortho`) too.

mod common;

use common::*;
use std::path::Path;

const NO_ARGS: &[&str] = &[];

/// `geoff3d run STAGE RUN ARGS…`.
fn run_stage<S: AsRef<std::ffi::OsStr>>(
    stage: &str,
    run: &Path,
    args: &[S],
) -> std::process::Output {
    geoff3d()
        .args(["run", stage])
        .arg(run)
        .args(args)
        .output()
        .unwrap()
}

fn same_outputs(a: &Path, b: &Path) {
    for f in [
        "points.ply",
        "points.laz",
        "points.copc.laz",
        "cameras.json",
        "dsm.tif",
        "orthophoto.tif",
        "sparse/0/images.txt",
        "sparse/0/points3D.txt",
    ] {
        assert!(
            std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap(),
            "{f} differs"
        );
    }
}

fn dag(run: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(run.join("dag.json")).unwrap()).unwrap()
}

#[test]
fn staged_run_is_byte_identical_to_one_process() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    ok(&geoff3d()
        .args(["synth", "--preset", "block", "--seed", "4", "--views", "40"])
        .args(["--width", "128", "--height", "96", "--out"])
        .arg(&scene)
        .output()
        .unwrap());
    // A fine voxel, so that the fusion grid's tiles (128 voxels) make several bands.
    let flags = [
        "--max-views",
        "12",
        "--seed",
        "2",
        "--perturb",
        "paper",
        "--voxel",
        "0.02",
    ];
    let whole = dir.path().join("whole");
    ok(&geoff3d()
        .arg("reconstruct")
        .arg(&scene)
        .arg("--out")
        .arg(&whole)
        .args(flags)
        .args(["--propagation-order", "level"])
        .output()
        .unwrap());

    let staged = dir.path().join("staged");
    let out = ok(&geoff3d()
        .args(["run", "prepare"])
        .arg(&scene)
        .arg("--out")
        .arg(&staged)
        .args(flags)
        .output()
        .unwrap());
    assert!(out.contains("levels"), "{out}");
    let d = dag(&staged);
    let chunks = d["chunks"].as_array().unwrap();
    assert!(chunks.len() > 3);
    // A chunk whose dependencies are not done is refused, and `finish` waits for all.
    let dependent = chunks
        .iter()
        .find(|c| !c["depends_on"].as_array().unwrap().is_empty())
        .unwrap();
    let fail = run_stage("chunk", &staged, &[dependent["id"].to_string()]);
    assert!(!fail.status.success());
    assert!(String::from_utf8_lossy(&fail.stderr).contains("a dependency"));
    let fail = run_stage("finish", &staged, NO_ARGS);
    assert!(String::from_utf8_lossy(&fail.stderr).contains("not done yet"));

    // Level by level, each level's chunks in reverse order.
    let levels = d["levels"].as_u64().unwrap();
    for level in 0..levels {
        let mut ids: Vec<String> = chunks
            .iter()
            .filter(|c| c["level"].as_u64() == Some(level))
            .map(|c| c["id"].to_string())
            .collect();
        ids.reverse();
        ok(&run_stage("chunk", &staged, &ids));
    }
    // Done once: kept; predicted again: the same artifact.
    let again = ok(&run_stage("chunk", &staged, &["1"]));
    assert!(again.contains("kept"), "{again}");
    let artifact = staged.join("chunks/chunk_00001.safetensors");
    let before = std::fs::read(&artifact).unwrap();
    std::fs::remove_file(&artifact).unwrap();
    ok(&run_stage("chunk", &staged, &["1"]));
    assert!(
        std::fs::read(&artifact).unwrap() == before,
        "artifact rewritten identically"
    );

    ok(&run_stage("finish", &staged, NO_ARGS));
    same_outputs(&whole, &staged);

    // Fusion as band tasks: align, the bands in reverse order, finish: the same bytes again.
    let out = ok(&run_stage("align", &staged, &["--bands", "3"]));
    assert!(out.contains("bands"), "{out}");
    let plan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(staged.join("fused/fusion.json")).unwrap())
            .unwrap();
    let n = plan["bands"].as_array().unwrap().len();
    assert!(n >= 2, "{plan}");
    for b in (0..n).rev() {
        ok(&run_stage("fuse", &staged, &[b.to_string()]));
    }
    let again = ok(&run_stage("fuse", &staged, &["0"]));
    assert!(again.contains("kept"), "{again}");
    let fail = run_stage("fuse", &staged, &[n.to_string()]);
    assert!(String::from_utf8_lossy(&fail.stderr).contains("bands 0 to"));
    std::fs::remove_file(staged.join("points.ply")).unwrap();
    ok(&run_stage("finish", &staged, NO_ARGS));
    same_outputs(&whole, &staged);
    let report = std::fs::read_to_string(staged.join("report.json")).unwrap();
    assert!(report.contains(&format!("fused in {n} bands")), "{report}");
    // The point files were put together from the bands' files, not written from the cloud.
    assert!(
        report.contains(&format!(
            "points.laz put together from the {n} fusion bands' parts"
        )),
        "{report}"
    );
    assert!(
        report.contains(&format!(
            "points.ply put together from the {n} fusion bands' clouds"
        )),
        "{report}"
    );
    // The finish took the alignment `run align` computed.
    assert!(
        report.contains("alignment taken from chunks/aligned.json"),
        "{report}"
    );
    // points.copc.laz in part tasks, one per band, in reverse order: put together by the
    // finish, the same bytes; a part lost: the finish writes the file itself and says why.
    let fail = run_stage("copc", &staged, &[n.to_string()]);
    assert!(String::from_utf8_lossy(&fail.stderr).contains("parts 0 to"));
    for k in (0..n).rev() {
        let out = ok(&run_stage("copc", &staged, &[k.to_string()]));
        assert!(out.contains("columns coded"), "{out}");
    }
    let again = ok(&run_stage("copc", &staged, &["0"]));
    assert!(again.contains("kept"), "{again}");
    ok(&run_stage("finish", &staged, NO_ARGS));
    same_outputs(&whole, &staged);
    let report = std::fs::read_to_string(staged.join("report.json")).unwrap();
    assert!(
        report.contains(&format!("points.copc.laz put together from its {n} parts")),
        "{report}"
    );
    std::fs::remove_file(staged.join("fused/copc_00001.part")).unwrap();
    ok(&run_stage("finish", &staged, NO_ARGS));
    same_outputs(&whole, &staged);
    let report = std::fs::read_to_string(staged.join("report.json")).unwrap();
    assert!(
        report.contains("points.copc.laz coded here, its parts could not be put together")
            && report.contains("copc_00001.part"),
        "{report}"
    );
    // A band's part lost: the finish codes points.laz itself, the same bytes, and says why.
    std::fs::remove_file(staged.join("fused/band_00000.lazpart")).unwrap();
    ok(&run_stage("finish", &staged, NO_ARGS));
    same_outputs(&whole, &staged);
    let report = std::fs::read_to_string(staged.join("report.json")).unwrap();
    assert!(
        report.contains("points.laz coded here, its bands' parts could not be put together")
            && report.contains("band_00000.lazpart"),
        "{report}"
    );
    // The orthophoto as part tasks: the finish leaves it to them, the parts run in reverse
    // order but part 0, which the assembly colours itself: the same bytes again.
    ok(&run_stage("finish", &staged, &["--ortho-bands", "3"]));
    assert!(!staged.join("orthophoto.tif").exists());
    let report = std::fs::read_to_string(staged.join("report.json")).unwrap();
    assert!(report.contains("orthophoto.tif left to"), "{report}");
    let plan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(staged.join("maps/ortho.json")).unwrap())
            .unwrap();
    let parts = plan["parts"].as_array().unwrap().len();
    assert!((2..=3).contains(&parts), "{plan}");
    let fail = run_stage("ortho", &staged, &[parts.to_string()]);
    assert!(String::from_utf8_lossy(&fail.stderr).contains("parts 0 to"));
    for p in (1..parts).rev() {
        let out = ok(&run_stage("ortho", &staged, &[p.to_string()]));
        assert!(out.contains("coloured from"), "{out}");
    }
    let again = ok(&run_stage("ortho", &staged, &["1"]));
    assert!(again.contains("kept"), "{again}");
    let out = ok(&run_stage("ortho", &staged, NO_ARGS));
    assert!(
        out.contains(&format!("{} of {parts} parts from tasks", parts - 1)),
        "{out}"
    );
    same_outputs(&whole, &staged);
    // Put together again: all parts from tasks now, the same file, the notes not repeated.
    let out = ok(&run_stage("ortho", &staged, NO_ARGS));
    assert!(out.contains(&format!("{parts} of {parts} parts")), "{out}");
    same_outputs(&whole, &staged);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(staged.join("report.json")).unwrap())
            .unwrap();
    assert!(report["outputs"]["files"]
        .as_array()
        .unwrap()
        .contains(&"orthophoto.tif".into()));
    assert!(report["outputs"]["ortho"]["width"].as_u64().is_some());
    let notes = report["notes"].to_string();
    assert!(!notes.contains("left to"), "{notes}");
    assert!(
        notes.contains(&format!("coloured in {parts} parts")),
        "{notes}"
    );
    // Parts of another DSM or other cameras are refused.
    let cameras = staged.join("cameras.json");
    let text = std::fs::read_to_string(&cameras).unwrap();
    std::fs::write(&cameras, format!("{text} ")).unwrap();
    let fail = run_stage("ortho", &staged, &["0"]);
    assert!(
        String::from_utf8_lossy(&fail.stderr).contains("made for another dsm.tif or cameras.json"),
        "{}",
        String::from_utf8_lossy(&fail.stderr)
    );
    std::fs::write(&cameras, text).unwrap();
    // A finish that makes the orthophoto itself removes the plan.
    ok(&run_stage("finish", &staged, NO_ARGS));
    assert!(!staged.join("maps/ortho.json").exists());
    same_outputs(&whole, &staged);
    // Sequential propagation cannot be staged.
    let fail = geoff3d()
        .args(["run", "prepare"])
        .arg(&scene)
        .arg("--out")
        .arg(dir.path().join("seq"))
        .args(["--propagation-order", "sequential"])
        .output()
        .unwrap();
    assert!(!fail.status.success());
    assert!(String::from_utf8_lossy(&fail.stderr).contains("level"));
}
