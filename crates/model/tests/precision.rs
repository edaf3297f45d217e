//! `--dtype bf16|f16` on the tiny fixtures: the final outputs against the reference's f32
//! outputs (no bf16-autocast reference fixture exists; the port's f32 path equals the
//! reference to 1e-4, see parity.rs).
//!
//! The tolerance comes from the formats' rounding unit u (bf16 2^-8, f16 2^-11). A product
//! rounds its two operands and its result: a relative error of at most 3u on each value.
//! Independent rounding errors add like a random walk, so after the K products on the longest
//! path through a network an output carries an error of about √K·3u relative to its magnitude
//! (the networks are normalised after every block, so errors do not grow geometrically). The
//! tiny fixtures have about 50 products on a path (patch embedding 1, encoder 2×4, decoder
//! 4×4, pose injection 2×4, point decoder 10, conv head about 6); with K ≤ 64, √K·3u is 24u:
//! 0.094 for bf16 and 0.012 for f16. The check allows `TOLERANCE_UNITS`·u·max|ref| per output,
//! the same bound written once for both formats, and also requires the low-precision run to
//! differ from f32 (the format really is applied).
//!
//! The tiny VGGT (tests/fixtures/vggt_tiny) has a longer path: patch embedding 1, encoder 2×4,
//! aggregator 5×2×4, then the camera head's four iterations of embedding, modulation, a trunk
//! of 2×4 and the pose MLP (4×12): about 100 products, so √100·3u = 30u.

mod common;

use common::*;

use candle_core::{DType, Device, Tensor};
use geoff3d_model::compare::diff;
use geoff3d_model::family::{load_any, AnyConfig};
use geoff3d_model::runner::inputs_from_named;
use geoff3d_model::Precision;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// √64 · 3 rounding units (the Pi3 family's tiny fixtures).
const TOLERANCE_UNITS: f32 = 24.0;
/// √100 · 3 rounding units (the tiny VGGT).
const VGGT_TOLERANCE_UNITS: f32 = 30.0;

/// The network outputs users see (the intermediates are covered by the f32 parity test).
const FINAL_OUTPUTS: [&str; 6] = [
    "points",
    "local_points",
    "rays",
    "conf",
    "camera_poses",
    "metric",
];

const VGGT_OUTPUTS: [&str; 7] = [
    "pose_enc",
    "depth",
    "depth_conf",
    "world_points",
    "world_points_conf",
    "extrinsic",
    "intrinsic",
];

fn load(path: &Path) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(path, &Device::Cpu)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// `max|Δ| / max|ref|` of each final output against the reference, and against f32.
fn relative_errors(root: &Path, outputs: &[&str], precision: Precision) -> Vec<(String, f32, f32)> {
    let cfg = AnyConfig::from_preset_or_file(root.join("config.json").to_str().unwrap()).unwrap();
    let inputs = inputs_from_named(&load(&root.join("inputs.safetensors"))).unwrap();
    let run = |p: Precision| {
        let (net, _) = load_any(&cfg, &root.join("weights.safetensors"), &Device::Cpu, p).unwrap();
        net.run_traced(&inputs).unwrap()
    };
    let low = run(precision);
    let exact = run(Precision::F32);
    let reference = load(&root.join("outputs.safetensors"));
    outputs
        .iter()
        .filter_map(|&name| {
            let want = reference.get(name)?.to_dtype(DType::F32).unwrap();
            let have = &low[name];
            let vs_ref = diff(name, have, &want).unwrap().relative();
            let vs_f32 = diff(name, have, &exact[name]).unwrap().relative();
            Some((name.to_string(), vs_ref, vs_f32))
        })
        .collect()
}

fn check(model: &str, precision: Precision) {
    check_at(
        &fixture(model),
        model,
        &FINAL_OUTPUTS,
        precision,
        TOLERANCE_UNITS,
    );
}

fn check_at(root: &Path, model: &str, outputs: &[&str], precision: Precision, units: f32) {
    let u = (2f32).powi(-(precision.significand_bits() as i32));
    let errors = relative_errors(root, outputs, precision);
    assert!(errors.len() >= 4, "{model}: outputs missing");
    let report: Vec<String> = errors
        .iter()
        .map(|(n, r, f)| format!("{n}: {r:.2e} vs reference ({:.1} u), {f:.2e} vs f32", r / u))
        .collect();
    println!("{model} {precision}:\n  {}", report.join("\n  "));
    for (name, vs_ref, _) in &errors {
        assert!(
            vs_ref.is_finite() && *vs_ref <= units * u,
            "{model} {precision}: {name} off by {vs_ref:.3e}·max|ref| > {units}·u\n{}",
            report.join("\n")
        );
    }
    assert!(
        errors.iter().any(|(_, _, vs_f32)| *vs_f32 > 0.0),
        "{model} {precision}: identical to f32, the format was not applied"
    );
}

#[test]
fn pi3_tiny_in_bf16_and_f16() {
    check("pi3_tiny", Precision::Bf16);
    check("pi3_tiny", Precision::F16);
}

#[test]
fn pi3x_tiny_in_bf16_and_f16() {
    check("pi3x_tiny", Precision::Bf16);
    check("pi3x_tiny", Precision::F16);
}

#[test]
fn geoff3d_tiny_in_bf16_and_f16() {
    check("geoff3d_tiny", Precision::Bf16);
    check("geoff3d_tiny", Precision::F16);
}

#[test]
fn vggt_tiny_in_bf16_and_f16() {
    let root = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/vggt_tiny"
    ));
    for precision in [Precision::Bf16, Precision::F16] {
        check_at(
            &root,
            "vggt_tiny",
            &VGGT_OUTPUTS,
            precision,
            VGGT_TOLERANCE_UNITS,
        );
    }
}
