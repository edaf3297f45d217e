//! AdamW with the authors' weight-decay rule and global-norm clipping against
//! `torch.optim.AdamW` + `clip_grad_norm_` (fixture made by scripts/make_adamw_fixture.py).
//! Tolerance 1e-6 relative per tensor: both sides compute in float32 with the same formulas;
//! the clipping norm is summed in another order (float32 there, f64 here).

use candle_core::{Device, Tensor, Var};
use geoff3d_train::optim::{clip_global_norm, AdamW, AdamWSettings, ParamGroups};
use std::collections::HashMap;

const NAMES: [&str; 3] = [
    "encoder.blocks.0.mlp.fc1.weight",
    "camera_head.fc_t.bias",
    "register_token",
];
const BASE_LR: [f64; 3] = [1e-4, 1e-1, 1e-2];

fn load(file: &str) -> HashMap<String, Tensor> {
    let path = format!("{}/tests/fixtures/adamw/{file}", env!("CARGO_MANIFEST_DIR"));
    candle_core::safetensors::load(&path, &Device::Cpu).unwrap()
}

fn max_abs(t: &Tensor) -> f32 {
    geoff3d_model::compare::max_abs(t).unwrap()
}

#[test]
fn five_steps_match_pytorch() {
    let inputs = load("inputs.safetensors");
    let want = load("outputs.safetensors");
    let vars: Vec<Var> = NAMES
        .iter()
        .map(|n| Var::from_tensor(&inputs[&format!("init.{n}")]).unwrap())
        .collect();
    let refs: Vec<&Var> = vars.iter().collect();
    let groups = ParamGroups::stage1();
    let decay: Vec<f64> = NAMES
        .iter()
        .zip(&vars)
        .map(|(n, v)| groups.weight_decay_of(n, v.rank()))
        .collect();
    assert_eq!(decay, vec![0.05, 0.0, 0.05]);
    let factors: Vec<f64> = inputs["lr_factor"].to_vec1().unwrap();
    let mut adamw = AdamW::new(&refs, AdamWSettings::default()).unwrap();
    for (t, factor) in factors.iter().enumerate() {
        let mut grads: Vec<Tensor> = NAMES
            .iter()
            .map(|n| inputs[&format!("grad.{t}.{n}")].clone())
            .collect();
        let norm = clip_global_norm(&mut grads, 1.0).unwrap();
        let want_norm: f32 = want[&format!("norm.{t}")].to_scalar().unwrap();
        assert!(
            (norm as f32 - want_norm).abs() <= 1e-6 * want_norm,
            "step {t} norm"
        );
        let lr: Vec<f64> = BASE_LR.iter().map(|b| b * factor).collect();
        adamw.update(&refs, &grads, &lr, &decay).unwrap();
        for (n, v) in NAMES.iter().zip(&vars) {
            let reference = &want[&format!("param.{t}.{n}")];
            let diff = max_abs(&(v.as_tensor() - reference).unwrap());
            assert!(diff <= 1e-6 * max_abs(reference), "step {t} {n}: {diff}");
        }
    }
    for (i, n) in NAMES.iter().enumerate() {
        for (have, key) in [
            (&adamw.moments[i].0, "exp_avg"),
            (&adamw.moments[i].1, "exp_avg_sq"),
        ] {
            let reference = &want[&format!("{key}.{n}")];
            let diff = max_abs(&(have - reference).unwrap());
            assert!(diff <= 1e-6 * max_abs(reference), "{key} {n}: {diff}");
        }
    }
}
