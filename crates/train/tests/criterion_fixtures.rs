//! The criterion against the reference's values and gradients (`shared/fixtures/train`): both
//! stages, the main and the edge case, every term, part, total and gradient.
//!
//! Tolerances. The fixtures' README measured how far float32 rounding alone moves the reference
//! (its inputs re-evaluated in float64): totals by ≤ 5e-8 relative, gradients by ≤ 3.1e-6 of
//! each tensor's max |·|. A port sums in other orders (and computes log1p as log(1 + x), atan2
//! in f64), so it may differ by several such roundings: tensors must agree to 3e-5·max|ref|
//! (about ten times the float32 noise), scalars to 2e-6 relative (about thirty float32 ulps,
//! the accumulated rounding of means over a few hundred pixels). The gravity term is a sum over
//! views of 1 − cos with cos ≈ 1, so its float32 rounding is absolute, in units of one ulp of 1
//! (1.2e-7): it must agree to 4 ulps per view.

use candle_core::{Device, Tensor};
use geoff3d_train::criterion::evaluate_named;
use geoff3d_train::Stage;
use std::collections::HashMap;
use std::path::PathBuf;

const TENSOR_TOLERANCE: f32 = 3e-5;
const SCALAR_TOLERANCE: f32 = 2e-6;

fn fixture(stage: u8, case: &str) -> PathBuf {
    let mut p = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/fixtures/train"
    ));
    p.push(format!("stage{stage}"));
    if case != "main" {
        p.push(case);
    }
    p
}

fn load(path: PathBuf) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(&path, &Device::Cpu)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn max_abs(t: &Tensor) -> f32 {
    geoff3d_model::compare::max_abs(t).unwrap()
}

fn check_case(stage: u8, case: &str) {
    let dir = fixture(stage, case);
    let inputs = load(dir.join("inputs.safetensors"));
    let want = load(dir.join("outputs.safetensors"));
    let got = evaluate_named(Stage::from_number(stage).unwrap(), &inputs).unwrap();
    let mut failures = Vec::new();
    let mut keys: Vec<&String> = want.keys().collect();
    keys.sort();
    for key in keys {
        let reference = &want[key];
        // The other stored YAML revision of stage 2 gives the same total by construction.
        let ours_key = if key == "loss.total_c0740603_yaml" {
            "loss.total"
        } else {
            key.as_str()
        };
        let Some(ours) = got.get(ours_key) else {
            failures.push(format!("{key}: not produced"));
            continue;
        };
        assert_eq!(ours.dims(), reference.dims(), "{key}: shape");
        let diff = max_abs(&(ours - reference).unwrap());
        let scale = max_abs(reference);
        let tolerance = if reference.rank() == 0 {
            SCALAR_TOLERANCE
        } else {
            TENSOR_TOLERANCE
        };
        let views = inputs["gt.valid_mask"].dims()[1] as f32;
        let allowed = if key == "loss.gravity" {
            4.0 * f32::EPSILON * views
        } else {
            tolerance * scale
        };
        if diff > allowed {
            failures.push(format!(
                "{key}: |Δ| {diff:.3e} > {allowed:.3e} (max|ref| {scale:.4e})"
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "stage {stage} {case}: {} of {} outputs differ:\n{}",
        failures.len(),
        want.len(),
        failures.join("\n")
    );
}

#[test]
fn stage1_main_case_matches_the_reference() {
    check_case(1, "main");
}

#[test]
fn stage1_edge_case_matches_the_reference() {
    check_case(1, "edge");
}

#[test]
fn stage2_main_case_matches_the_reference() {
    check_case(2, "main");
}

#[test]
fn stage2_edge_case_matches_the_reference() {
    check_case(2, "edge");
}

#[test]
fn unused_outputs_get_exactly_zero_gradient() {
    let inputs = load(fixture(2, "main").join("inputs.safetensors"));
    let got = evaluate_named(Stage::Two, &inputs).unwrap();
    for key in [
        "grad.pred.conf",
        "grad.pred.depth_along_ray",
        "grad.model.conf",
    ] {
        assert_eq!(max_abs(got.get(key).unwrap()), 0.0, "{key}");
    }
    let poses = got.get("grad.model.camera_poses").unwrap();
    assert_eq!(
        max_abs(&poses.narrow(2, 3, 1).unwrap()),
        0.0,
        "last pose row"
    );
}

#[test]
fn a_missing_input_is_named_in_the_error() {
    let mut inputs = load(fixture(1, "main").join("inputs.safetensors"));
    inputs.remove("gt.valid_mask");
    let err = evaluate_named(Stage::One, &inputs).unwrap_err().to_string();
    assert!(err.contains("gt.valid_mask"), "{err}");
    let mut inputs = load(fixture(1, "main").join("inputs.safetensors"));
    let short = inputs["pred.cam_quats"].narrow(2, 0, 3).unwrap();
    inputs.insert("pred.cam_quats".into(), short);
    let err = evaluate_named(Stage::One, &inputs).unwrap_err().to_string();
    assert!(
        err.contains("pred.cam_quats") && err.contains("[2, 3, 3]"),
        "{err}"
    );
}
