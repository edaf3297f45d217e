//! The full presets reproduce the released checkpoints' state-dict manifests exactly (names,
//! shapes and order), and the fixture configs reproduce the tiny weights' keys; both are built
//! from the config alone, without allocating the model.

mod common;

use common::*;

use geoff3d_model::inspect::parameter_manifest;
use geoff3d_model::params::parse_manifest;
use geoff3d_model::ModelConfig;
use std::path::PathBuf;

fn check(cfg: &ModelConfig, manifest: PathBuf, tensors: usize, values: Option<usize>) {
    let text = std::fs::read_to_string(&manifest)
        .unwrap_or_else(|e| panic!("{}: {e}", manifest.display()));
    let want = parse_manifest(&text);
    let got = parameter_manifest(cfg).unwrap();
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert_eq!(g, w, "{}: entry {i} differs", manifest.display());
    }
    assert_eq!(got.len(), want.len(), "{}: entry count", manifest.display());
    assert_eq!(got.len(), tensors);
    if let Some(values) = values {
        assert_eq!(
            got.iter()
                .map(|(_, s)| s.iter().product::<usize>())
                .sum::<usize>(),
            values
        );
    }
}

#[test]
fn full_presets_match_keys_full() {
    let dir = fixtures().join("keys_full");
    check(
        &ModelConfig::preset("pi3").unwrap(),
        dir.join("pi3.txt"),
        1210,
        Some(958_696_738),
    );
    check(
        &ModelConfig::preset("pi3x").unwrap(),
        dir.join("pi3x.txt"),
        1873,
        Some(1_360_032_439),
    );
    check(
        &ModelConfig::preset("geoff3d").unwrap(),
        dir.join("geoff3d.txt"),
        1692,
        Some(1_279_438_518),
    );
}

#[test]
fn tiny_configs_match_fixture_keys() {
    for (case, tensors) in [
        ("pi3_tiny", None),
        ("pi3x_tiny", Some(465)),
        ("geoff3d_tiny", Some(392)),
    ] {
        let dir = fixtures().join(case);
        let cfg =
            ModelConfig::from_preset_or_file(dir.join("config.json").to_str().unwrap()).unwrap();
        let want = parse_manifest(&std::fs::read_to_string(dir.join("keys.txt")).unwrap());
        let n = tensors.unwrap_or(want.len());
        check(&cfg, dir.join("keys.txt"), n, None);
    }
}
