//! `geoff3d weights inspect` and `geoff3d weights run` on the tiny parity fixtures.

mod common;

use common::*;

use std::path::PathBuf;

fn fixtures() -> PathBuf {
    shared().join("fixtures/model")
}

#[test]
fn inspect_reports_variant_count_and_keys() {
    let dir = fixtures().join("pi3x_tiny");
    let out = geoff3d()
        .args(["weights", "inspect"])
        .arg(dir.join("weights.safetensors"))
        .arg("--config")
        .arg(dir.join("config.json"))
        .output()
        .unwrap();
    ok(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("variant: pi3x"), "{text}");
    assert!(text.contains("parameters: 988705"), "{text}");
    assert!(text.contains("tensors: 465"), "{text}");
    assert!(
        text.contains("missing: 0") && text.contains("unexpected: 0"),
        "{text}"
    );

    // Against the full preset every key is mis-shaped: the command says so instead of failing.
    let out = geoff3d()
        .args(["weights", "inspect"])
        .arg(dir.join("weights.safetensors"))
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("checked against: pi3x") && !text.contains("mis-shaped: 0"),
        "{text}"
    );
}

/// `geoff3d weights run` on a fixture's config, weights and inputs, writing `out`.
fn run_fixture(
    dir: &std::path::Path,
    out: &std::path::Path,
    extra: &[&str],
) -> std::process::Output {
    run_with_weights(dir, &dir.join("weights.safetensors"), out, extra)
}

/// The same with other weights for the fixture's config.
fn run_with_weights(
    dir: &std::path::Path,
    weights: &std::path::Path,
    out: &std::path::Path,
    extra: &[&str],
) -> std::process::Output {
    geoff3d()
        .args(["weights", "run", "--config"])
        .arg(dir.join("config.json"))
        .arg("--weights")
        .arg(weights)
        .arg("--inputs")
        .arg(dir.join("inputs.safetensors"))
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn run_writes_fixture_named_outputs() {
    let dir = fixtures().join("pi3_tiny");
    let tmp = tempfile::tempdir().unwrap();
    let out_path = tmp.path().join("out.safetensors");
    let out = run_fixture(&dir, &out_path, &[]);
    ok(&out);
    let bytes = std::fs::read(&out_path).unwrap();
    let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = String::from_utf8_lossy(&bytes[8..8 + header_len]);
    for name in [
        "points",
        "local_points",
        "conf",
        "camera_poses",
        "encoder.block_1",
        "decoder.concat",
        "point_head.raw",
    ] {
        assert!(
            header.contains(&format!("\"{name}\"")),
            "{name} missing from {header}"
        );
    }

    let bad = geoff3d()
        .args(["weights", "run", "--config", "pi3", "--weights"])
        .arg(dir.join("weights.safetensors"))
        .arg("--inputs")
        .arg(dir.join("inputs.safetensors"))
        .arg("--out")
        .arg(&out_path)
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("mis-shaped"));
}

#[test]
fn run_takes_a_dtype_and_refuses_an_unknown_one() {
    let dir = fixtures().join("pi3_tiny");
    let tmp = tempfile::tempdir().unwrap();
    let run = |dtype: &str| {
        let out = tmp.path().join(format!("{dtype}.safetensors"));
        run_fixture(&dir, &out, &["--dtype", dtype])
    };
    let out = run("bf16");
    ok(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("bf16"));
    let f32_out = run("f32");
    ok(&f32_out);
    // The two runs really differ (bf16 rounds every product).
    let a = std::fs::read(tmp.path().join("bf16.safetensors")).unwrap();
    let b = std::fs::read(tmp.path().join("f32.safetensors")).unwrap();
    assert_ne!(a, b);
    let bad = run("int8");
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("int8") && err.contains("f32, bf16, f16"),
        "{err}"
    );
}

fn compare(
    output: &std::path::Path,
    reference: &std::path::Path,
    extra: &[&str],
) -> std::process::Output {
    geoff3d()
        .args(["weights", "compare"])
        .arg(output)
        .arg(reference)
        .args(extra)
        .output()
        .unwrap()
}

/// The check the GPU script makes: the final outputs of a run against the reference's.
#[test]
fn compare_passes_the_port_and_fails_other_weights() {
    let dir = fixtures().join("pi3x_tiny");
    let reference = dir.join("outputs.safetensors");
    let keys = [
        "--keys",
        "points,local_points,camera_poses,conf,rays,metric",
    ];
    let tmp = tempfile::tempdir().unwrap();
    let port = tmp.path().join("port.safetensors");
    ok(&run_fixture(&dir, &port, &[]));
    let out = compare(&port, &reference, &keys);
    ok(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("6 tensors within 1.0e-4; worst"), "{text}");

    // Synthetic weights of the same config: the same names and shapes, other numbers.
    let synthetic = tmp.path().join("synthetic.safetensors");
    let init = geoff3d()
        .args(["weights", "init", "--config"])
        .arg(dir.join("config.json"))
        .arg("--out")
        .arg(&synthetic)
        .output()
        .unwrap();
    ok(&init);
    assert!(
        String::from_utf8_lossy(&init.stdout)
            .contains("465 tensors, 988711 parameters and buffers"),
        "{}",
        String::from_utf8_lossy(&init.stdout)
    );
    let other = tmp.path().join("other.safetensors");
    ok(&run_with_weights(&dir, &synthetic, &other, &[]));
    let out = compare(&other, &reference, &keys);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("exceed the tolerance") && err.contains("points"),
        "{err}"
    );

    // A name the output lacks is an error that names it.
    let out = compare(&port, &reference, &["--keys", "points,no_such_tensor"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no_such_tensor"));
}

#[test]
fn vggt_is_inspected_run_and_compared_like_the_pi3_family() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../model/tests/fixtures/vggt_tiny");
    let inspect = |extra: &[&str]| {
        let out = geoff3d()
            .args(["weights", "inspect"])
            .arg(dir.join("weights.safetensors"))
            .args(extra)
            .output()
            .unwrap();
        ok(&out)
    };
    let config = dir.join("config.json");
    let text = inspect(&["--config", config.to_str().unwrap()]);
    assert!(
        text.contains("variant: vggt")
            && text.contains("checked against: vggt_tiny")
            && text.contains("missing: 0")
            && text.contains("mis-shaped: 0")
            && text.contains("unexpected: 0"),
        "{text}"
    );
    // Detected without a config, and checked against the released VGGT-1B's sizes.
    let text = inspect(&[]);
    assert!(
        text.contains("variant: vggt")
            && text.contains("checked against: vggt")
            && !text.contains("mis-shaped: 0"),
        "{text}"
    );
    let tmp = tempfile::tempdir().unwrap();
    let out_path = tmp.path().join("out.safetensors");
    ok(&run_fixture(&dir, &out_path, &[]));
    let compared = geoff3d()
        .args(["weights", "compare"])
        .arg(&out_path)
        .arg(dir.join("outputs.safetensors"))
        .output()
        .unwrap();
    let text = ok(&compared);
    assert!(text.contains("tensors within 1.0e-4"), "{text}");
}
