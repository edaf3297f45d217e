//! VGGT against the reference PyTorch code (tests/fixtures/vggt_tiny, made by
//! scripts/make_vggt_fixtures.py): every tensor of each case's `outputs.safetensors`, final
//! outputs and intermediates stage by stage, within max|port − ref| ≤ 1e-4 · max|ref|; and the
//! full-size preset's parameters against the official `VGGT()`'s state-dict manifest, built
//! without allocating.

mod common;

use candle_core::{DType, Device, Tensor};
use common::parity_failures;
use geoff3d_model::family::{load_any, vggt_manifest, AnyConfig, AnyNetwork};
use geoff3d_model::params::parse_manifest;
use geoff3d_model::runner::inputs_from_named;
use geoff3d_model::vggt::VggtConfig;
use geoff3d_model::Precision;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

fn fixtures() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures"))
}

fn load(path: &Path) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(path, &Device::Cpu)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn tiny_config() -> AnyConfig {
    let path = fixtures().join("vggt_tiny/config.json");
    AnyConfig::from_preset_or_file(path.to_str().unwrap()).unwrap()
}

/// Runs `case`'s inputs and compares every reference tensor; returns how many.
fn check_case(case: &str) -> usize {
    let root = fixtures().join("vggt_tiny");
    let dir = root.join(case);
    let cfg = tiny_config();
    let (net, report) = load_any(
        &cfg,
        &root.join("weights.safetensors"),
        &Device::Cpu,
        Precision::F32,
    )
    .unwrap();
    assert!(matches!(net, AnyNetwork::Vggt(_)));
    assert!(report.unexpected.is_empty(), "{:?}", report.unexpected);
    let inputs = inputs_from_named(&load(&dir.join("inputs.safetensors"))).unwrap();
    let got = net.run_traced(&inputs).unwrap();
    let reference = load(&dir.join("outputs.safetensors"));
    let failures = parity_failures(&reference, &got, |_, have, want| (have, want));
    assert!(
        failures.is_empty(),
        "vggt_tiny/{case}: {} of {} tensors differ:\n{}",
        failures.len(),
        reference.len(),
        failures.join("\n")
    );
    reference.len()
}

#[test]
fn vggt_tiny_matches_reference() {
    assert!(check_case(".") > 40);
}

#[test]
fn vggt_tiny_two_views_at_another_size_match_reference() {
    assert!(check_case("case_28x42_n2") > 40);
}

#[test]
fn the_tiny_config_asks_for_the_fixture_weights_in_state_dict_order() {
    let AnyConfig::Vggt(cfg) = tiny_config() else {
        panic!("the fixture's config is not read as VGGT");
    };
    let text = std::fs::read_to_string(fixtures().join("vggt_tiny/keys.txt")).unwrap();
    assert_eq!(vggt_manifest(&cfg).unwrap(), parse_manifest(&text));
}

/// The released checkpoint holds the tracking head too; everything else is built, in order.
#[test]
fn the_full_preset_matches_the_released_manifest_but_the_tracking_head() {
    let text = std::fs::read_to_string(fixtures().join("vggt_keys_full.txt")).unwrap();
    let all = parse_manifest(&text);
    let (tracking, built): (Vec<_>, Vec<_>) = all
        .into_iter()
        .partition(|(name, _)| name.starts_with("track_head."));
    assert!(!tracking.is_empty());
    let got = vggt_manifest(&VggtConfig::full_size()).unwrap();
    for (i, (g, w)) in got.iter().zip(&built).enumerate() {
        assert_eq!(g, w, "entry {i} differs");
    }
    assert_eq!(got.len(), built.len());
}

/// The released checkpoint carries `track_head.*`: loading leaves it unused without calling
/// it unexpected, and `weights inspect` does not list it.
#[test]
fn a_checkpoint_with_the_tracking_head_loads_and_inspects_clean() {
    let root = fixtures().join("vggt_tiny");
    let mut tensors = load(&root.join("weights.safetensors"));
    tensors.insert(
        "track_head.feature_extractor.norm.weight".into(),
        Tensor::ones(8, DType::F32, &Device::Cpu).unwrap(),
    );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("with_tracking.safetensors");
    candle_core::safetensors::save(&tensors, &path).unwrap();
    let cfg = tiny_config();
    let (_, report) = load_any(&cfg, &path, &Device::Cpu, Precision::F32).unwrap();
    assert!(report.unexpected.is_empty(), "{:?}", report.unexpected);
    let r = geoff3d_model::inspect::inspect(&path, Some(&cfg)).unwrap();
    assert_eq!(r.network, Some("vggt"));
    assert!(r.missing.is_empty() && r.mismatched.is_empty() && r.unexpected.is_empty());
    // Another stray tensor is still reported.
    tensors.insert(
        "aggregator.stray".into(),
        Tensor::ones(1, DType::F32, &Device::Cpu).unwrap(),
    );
    candle_core::safetensors::save(&tensors, &path).unwrap();
    let (_, report) = load_any(&cfg, &path, &Device::Cpu, Precision::F32).unwrap();
    assert_eq!(report.unexpected, vec!["aggregator.stray".to_string()]);
}
