//! Parity with the reference PyTorch networks: every tensor of each fixture's
//! `outputs.safetensors` (final outputs and intermediates, stage by stage) must match within
//! max|port − ref| ≤ 1e-4 · max|ref| (the fixture README's tolerance for an f32 port).

mod common;

use common::*;

use candle_core::{Device, Tensor};
use geoff3d_model::runner::{inputs_from_named, load_network, run_traced};
use geoff3d_model::ModelConfig;
use std::collections::HashMap;
use std::path::PathBuf;

fn load(path: &PathBuf) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(path, &Device::Cpu)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Keep only the views whose mask is set (for outputs that are defined on posed views only).
fn select_views(t: &Tensor, mask: &[bool]) -> Tensor {
    let idx: Vec<u32> = mask
        .iter()
        .enumerate()
        .filter(|(_, &m)| m)
        .map(|(i, _)| i as u32)
        .collect();
    let idx = Tensor::from_vec(idx.clone(), idx.len(), &Device::Cpu).unwrap();
    t.squeeze(0).unwrap().index_select(&idx, 0).unwrap()
}

/// Run `case_dir`'s inputs through the network of `model_dir` and compare every reference
/// tensor; returns the number compared.
fn check_case(model_dir: &str, case_dir: &str) -> usize {
    let root = fixtures().join(model_dir);
    let case = root.join(case_dir);
    let cfg = ModelConfig::from_preset_or_file(root.join("config.json").to_str().unwrap()).unwrap();
    let (net, report) =
        load_network(&cfg, &root.join("weights.safetensors"), &Device::Cpu).unwrap();
    assert!(
        report.unexpected.is_empty(),
        "unexpected keys: {:?}",
        report.unexpected
    );
    let inputs = inputs_from_named(&load(&case.join("inputs.safetensors"))).unwrap();
    let got = run_traced(&net, &inputs).unwrap();
    let reference = load(&case.join("outputs.safetensors"));
    let pose_mask: Option<Vec<bool>> = reference.get("encode.pose_mask_effective").map(|m| {
        m.flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .map(|&v| v != 0.0)
            .collect()
    });
    // The pose-injection output of unposed views is discarded by the reference; compare
    // posed views only.
    let failures = parity_failures(&reference, &got, |name, have, want| {
        match (name.starts_with("pose_inject_"), &pose_mask) {
            (true, Some(m)) => (select_views(&have, m), select_views(&want, m)),
            _ => (have, want),
        }
    });
    assert!(
        failures.is_empty(),
        "{model_dir}/{case_dir}: {} of {} tensors differ:\n{}",
        failures.len(),
        reference.len(),
        failures.join("\n")
    );
    reference.len()
}

#[test]
fn pi3_tiny_matches_reference() {
    assert!(check_case("pi3_tiny", ".") > 20);
}

#[test]
fn pi3x_tiny_matches_reference() {
    assert!(check_case("pi3x_tiny", ".") > 40);
}

#[test]
fn pi3x_tiny_without_depth_matches_reference() {
    assert!(check_case("pi3x_tiny", "extra_case_nodepth") > 20);
}

#[test]
fn geoff3d_tiny_matches_reference() {
    assert!(check_case("geoff3d_tiny", ".") > 40);
}
