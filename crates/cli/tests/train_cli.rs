//! `geoff3d train loss` on the criterion fixtures: the file it writes holds every key of the
//! reference's outputs (the values themselves are checked in geoff3d-train's fixture tests),
//! and bad input is refused with a message that names it.

mod common;

use common::*;

#[test]
fn train_loss_writes_the_fixture_keys_and_the_reference_total() {
    let dir = shared().join("fixtures/train/stage1");
    let work = tempfile::tempdir().unwrap();
    let out_file = work.path().join("loss.safetensors");
    let out = geoff3d()
        .args(["train", "loss", "--stage", "1", "--inputs"])
        .arg(dir.join("inputs.safetensors"))
        .arg("--out")
        .arg(&out_file)
        .output()
        .unwrap();
    let text = ok(&out);
    assert!(text.contains("| world_points_excl | 1 |"), "{text}");
    let ours = candle_core::safetensors::load(&out_file, &candle_core::Device::Cpu).unwrap();
    let reference =
        candle_core::safetensors::load(dir.join("outputs.safetensors"), &candle_core::Device::Cpu)
            .unwrap();
    let mut missing: Vec<&String> = reference
        .keys()
        .filter(|k| !ours.contains_key(*k))
        .collect();
    missing.sort();
    assert!(missing.is_empty(), "not written: {missing:?}");
    let total = |m: &std::collections::HashMap<String, candle_core::Tensor>| {
        m["loss.total"].to_scalar::<f32>().unwrap()
    };
    assert!((total(&ours) - total(&reference)).abs() <= 2e-6 * total(&reference));
    assert!(
        text.contains(&format!("| total | | {:.7} |", total(&ours))),
        "{text}"
    );
}

#[test]
fn train_loss_refuses_bad_input() {
    let work = tempfile::tempdir().unwrap();
    // The error of `train loss` on `inputs`.
    let refusal = |inputs: &std::path::Path| {
        let out = geoff3d()
            .args(["train", "loss", "--stage", "1", "--inputs"])
            .arg(inputs)
            .arg("--out")
            .arg(work.path().join("o.safetensors"))
            .output()
            .unwrap();
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    let err = refusal(&work.path().join("absent.safetensors"));
    assert!(err.contains("absent.safetensors"), "{err}");
    // A tensor file without the batch: the first missing name is reported.
    let err = refusal(&shared().join("fixtures/model/pi3_tiny/weights.safetensors"));
    assert!(err.contains("missing tensor `gt.valid_mask`"), "{err}");

    let out = geoff3d()
        .args([
            "train", "loss", "--stage", "3", "--inputs", "x", "--out", "y",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
}

/// A tiny GeoFF3D trained for a few steps on a small simulated scene.
fn train_run(
    scene: &std::path::Path,
    out: &std::path::Path,
    stop_after: Option<u32>,
    resume: bool,
    threads: Option<&str>,
) -> String {
    ok(&train_command(scene, out, stop_after, resume, threads)
        .output()
        .unwrap())
}

/// The command [`train_run`] runs.
fn train_command(
    scene: &std::path::Path,
    out: &std::path::Path,
    stop_after: Option<u32>,
    resume: bool,
    threads: Option<&str>,
) -> std::process::Command {
    let config = shared().join("fixtures/model/geoff3d_tiny/config.json");
    let mut cmd = geoff3d();
    cmd.args(["train", "--stage", "1", "--data"])
        .arg(scene)
        .arg("--model-config")
        .arg(&config)
        .arg("--out")
        .arg(out)
        .args(["--steps", "3"])
        .args([
            "--accumulation",
            "2",
            "--resolution",
            "42",
            "--max-views",
            "3",
        ])
        .args([
            "--images-per-batch",
            "3",
            "--lr",
            "1e-4",
            "--checkpoint-every",
            "1",
        ]);
    if resume {
        cmd.arg("--resume");
    }
    if let Some(n) = stop_after {
        cmd.args(["--stop-after", &n.to_string()]);
    }
    if let Some(t) = threads {
        cmd.env("RAYON_NUM_THREADS", t);
    }
    cmd
}

/// log.jsonl without the wall-clock field.
fn log_without_times(run: &std::path::Path) -> Vec<String> {
    std::fs::read_to_string(run.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("seconds");
            v.to_string()
        })
        .collect()
}

#[test]
fn training_resumes_bit_for_bit_and_does_not_depend_on_threads() {
    let work = tempfile::tempdir().unwrap();
    let scene = work.path().join("scene");
    ok(&geoff3d()
        .args([
            "synth", "--preset", "block", "--seed", "3", "--views", "12", "--width", "64",
            "--height", "48", "--out",
        ])
        .arg(&scene)
        .output()
        .unwrap());
    let straight = work.path().join("straight");
    let text = train_run(&scene, &straight, None, false, None);
    assert!(text.contains("step 3 of 3"), "{text}");
    let split = work.path().join("split");
    // Two steps on one thread, then the rest on the default pool.
    train_run(&scene, &split, Some(2), false, Some("1"));
    let resumed = train_run(&scene, &split, None, true, None);
    assert!(resumed.contains("step 3 of 3"), "{resumed}");
    for file in [
        "checkpoint-last.safetensors",
        "optimizer-last.safetensors",
        "state.json",
    ] {
        assert!(
            std::fs::read(straight.join(file)).unwrap() == std::fs::read(split.join(file)).unwrap(),
            "{file} differs between a straight and a resumed run"
        );
    }
    assert_eq!(log_without_times(&straight), log_without_times(&split));
    assert_eq!(log_without_times(&straight).len(), 3);

    // The checkpoint loads as GeoFF3D weights.
    let out = geoff3d()
        .args(["weights", "inspect"])
        .arg(straight.join("checkpoint-last.safetensors"))
        .arg("--config")
        .arg(shared().join("fixtures/model/geoff3d_tiny/config.json"))
        .output()
        .unwrap();
    let text = ok(&out);
    assert!(
        text.contains("variant: geoff3d") && text.contains("missing: 0"),
        "{text}"
    );

    // Refusals: a second fresh run into the same directory, a resume with other settings.
    let again = geoff3d()
        .args(["train", "--stage", "1", "--data"])
        .arg(&scene)
        .arg("--model-config")
        .arg(shared().join("fixtures/model/geoff3d_tiny/config.json"))
        .arg("--out")
        .arg(&straight)
        .output()
        .unwrap();
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("--resume"));
    // A checkpoint that is not this network's weights is refused on resume, not half-used.
    std::fs::copy(
        shared().join("fixtures/model/pi3_tiny/weights.safetensors"),
        split.join("checkpoint-last.safetensors"),
    )
    .unwrap();
    let foreign = train_command(&scene, &split, None, true, None)
        .output()
        .unwrap();
    assert!(!foreign.status.success());
    assert!(
        String::from_utf8_lossy(&foreign.stderr).contains("cannot resume"),
        "{}",
        String::from_utf8_lossy(&foreign.stderr)
    );
}

#[test]
fn bench_train_step_reports_each_part() {
    let out = geoff3d()
        .args(["bench", "train-step", "--model-config"])
        .arg(shared().join("fixtures/model/geoff3d_tiny/config.json"))
        .args(["--with-optimizer", "--width", "42", "--height", "28"])
        .output()
        .unwrap();
    let text = ok(&out);
    for part in [
        "| forward + criterion |",
        "| backward |",
        "| clip + AdamW update | 0",
    ] {
        assert!(text.contains(part), "{part}: {text}");
    }
    let bad = geoff3d()
        .args(["bench", "train-step", "--width", "50"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("multiples of 14"));
}
