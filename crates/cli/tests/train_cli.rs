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
    let missing = work.path().join("absent.safetensors");
    let out = geoff3d()
        .args(["train", "loss", "--stage", "2", "--inputs"])
        .arg(&missing)
        .arg("--out")
        .arg(work.path().join("o.safetensors"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("absent.safetensors"), "{err}");

    // A tensor file without the batch: the first missing name is reported.
    let weights = shared().join("fixtures/model/pi3_tiny/weights.safetensors");
    let out = geoff3d()
        .args(["train", "loss", "--stage", "1", "--inputs"])
        .arg(&weights)
        .arg("--out")
        .arg(work.path().join("o.safetensors"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("missing tensor `gt.valid_mask`"), "{err}");

    let out = geoff3d()
        .args([
            "train", "loss", "--stage", "3", "--inputs", "x", "--out", "y",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
}
