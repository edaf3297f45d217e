//! Back-propagation through the networks: with trainable parameters the forward takes candle's
//! differentiable paths (see `geoff3d_model::autograd`) and must give the same outputs as the
//! inference kernels, and its parameter gradients must be the derivative of that forward.
//!
//! The forward itself is checked against PyTorch by the parity tests. Here, on the same tiny
//! fixtures, a fixed objective L = Σ_k mean(out_k ∘ r_k) over the outputs is differentiated,
//! and for each top-level module a directional derivative along a random direction δ of that
//! module's parameters, ⟨∇L, δ⟩, is compared with the central difference
//! (L(θ + hδ) − L(θ − hδ))/2h, extrapolated from h and h/2 (Richardson) to cancel the
//! curvature term. δ is scaled like the parameters and h = 1e-3. What is left is measured, not
//! assumed: the ReLUs of the conv heads put kinks within reach of any step, so agreement is
//! O(h) there (up to 10.5 % at h = 1e-3 on the GeoFF3D confidence decoder, 4.4 % at h/4; the
//! last linear layers agree to 0.1 %), and the float32 forward puts a floor of ~3e-5 under the
//! differences. Hence 12 % + 3e-5. Before the differentiable paths existed, whole modules had
//! no gradient or a gradient cut at the RoPE kernel; such errors are 100 %.

mod common;

use common::*;

use candle_core::{Device, Tensor};
use geoff3d_model::params::{CheckpointSource, Params, TrainableParams, WeightFile};
use geoff3d_model::runner::inputs_from_named;
use geoff3d_model::{Inputs, ModelConfig, Network, Trace};
use std::collections::BTreeMap;

const STEP: f64 = 1e-3;
const RELATIVE_TOLERANCE: f64 = 0.12;
const ABSOLUTE_FLOOR: f64 = 3e-5;

/// Deterministic values in [−1, 1] (a 64-bit LCG), so the test needs no RNG crate.
fn pseudo_random(n: usize, seed: u64) -> Vec<f32> {
    let mut state = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

fn setup(case: &str) -> (ModelConfig, TrainableParams, Inputs) {
    let root = fixture(case);
    let cfg = ModelConfig::from_preset_or_file(root.join("config.json").to_str().unwrap()).unwrap();
    let file = WeightFile::open(&root.join("weights.safetensors")).unwrap();
    let mut source = CheckpointSource::new(&file, &Device::Cpu);
    let mut init = TrainableParams::initialise(&mut source);
    Network::load(&cfg, &mut Params::new(&mut init), &Device::Cpu).unwrap();
    let params = init.finish();
    let named =
        candle_core::safetensors::load(root.join("inputs.safetensors"), &Device::Cpu).unwrap();
    (cfg, params, inputs_from_named(&named).unwrap())
}

fn forward(
    cfg: &ModelConfig,
    params: &mut TrainableParams,
    inputs: &Inputs,
) -> BTreeMap<String, Tensor> {
    let net = Network::load(cfg, &mut Params::new(params), &Device::Cpu).unwrap();
    net.forward(inputs, &mut Trace::off())
        .unwrap()
        .into_iter()
        .collect()
}

/// Per output, its mean |value| at the fixture's weights: each output's term is divided by it,
/// so that large outputs (world points in metres) do not drown the others in rounding.
fn magnitudes(outputs: &BTreeMap<String, Tensor>) -> BTreeMap<String, f64> {
    outputs
        .iter()
        .map(|(k, t)| {
            let m: f32 = t.abs().unwrap().mean_all().unwrap().to_scalar().unwrap();
            (k.clone(), (m as f64).max(1e-6))
        })
        .collect()
}

/// L = Σ_k mean(out_k ∘ r_k)/m_k over the outputs, with fixed r_k and magnitudes m_k.
fn objective(outputs: &BTreeMap<String, Tensor>, scale: &BTreeMap<String, f64>) -> Tensor {
    // Summed in f64: the rounding of a float32 mean over thousands of values would otherwise
    // be the floor of the finite differences.
    let mut total = Tensor::zeros((), candle_core::DType::F64, &Device::Cpu).unwrap();
    for (k, (name, t)) in outputs.iter().enumerate() {
        let t = &t.to_dtype(candle_core::DType::F64).unwrap();
        if name.starts_with("world_translation") {
            continue; // prior statistics, not functions of the parameters
        }
        let r = Tensor::from_vec(
            pseudo_random(t.elem_count(), k as u64 + 1),
            t.dims(),
            &Device::Cpu,
        )
        .unwrap()
        .to_dtype(candle_core::DType::F64)
        .unwrap();
        let term = ((t * r).unwrap().mean_all().unwrap() / scale[name]).unwrap();
        total = (total + term).unwrap();
    }
    total
}

fn check_gradients(case: &str) {
    let (cfg, mut params, inputs) = setup(case);

    // The differentiable paths compute the same outputs as the inference kernels.
    let reference = {
        let root = fixture(case);
        let (net, _) = geoff3d_model::runner::load_network(
            &cfg,
            &root.join("weights.safetensors"),
            &Device::Cpu,
        )
        .unwrap();
        net.forward(&inputs, &mut Trace::off()).unwrap()
    };
    let outputs = forward(&cfg, &mut params, &inputs);
    for (name, want) in &reference {
        let have = &outputs[name];
        let diff = max_abs(&(have - want).unwrap());
        assert!(
            diff <= 1e-5 * max_abs(want).max(1e-6),
            "{case} {name}: {diff}"
        );
    }

    let scale = magnitudes(&outputs);
    let loss = objective(&outputs, &scale);
    let grads = loss.backward().unwrap();
    let without: Vec<&str> = params
        .vars()
        .iter()
        .filter(|(_, v)| grads.get(v.as_tensor()).is_none())
        .map(|(n, _)| n.as_str())
        .collect();
    assert!(without.is_empty(), "{case}: no gradient for {without:?}");

    // Group the parameters by top-level module.
    let mut groups: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for (i, (name, _)) in params.vars().iter().enumerate() {
        let module = name.split('.').next().unwrap_or(name).to_string();
        groups.entry(module).or_default().push(i);
    }
    let originals: Vec<Tensor> = params
        .vars()
        .iter()
        .map(|(_, v)| v.as_tensor().copy().unwrap())
        .collect();
    let mut failures = Vec::new();
    for (g, (module, members)) in groups.iter().enumerate() {
        let mut predicted = 0f64;
        let mut directions = Vec::with_capacity(members.len());
        for (j, &i) in members.iter().enumerate() {
            let theta = &originals[i];
            let signs = pseudo_random(theta.elem_count(), 1000 + (g * 97 + j) as u64);
            let signs = Tensor::from_vec(signs, theta.dims(), &Device::Cpu).unwrap();
            // δ scaled like the parameter itself, so h is a relative step.
            let delta = (signs * (theta.abs().unwrap() + 0.01).unwrap()).unwrap();
            let grad = grads.get(params.vars()[i].1.as_tensor()).unwrap();
            predicted += (grad * &delta)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap() as f64;
            directions.push(delta);
        }
        let mut at = |offset: f64| -> f64 {
            for (&i, delta) in members.iter().zip(&directions) {
                let moved = (&originals[i] + (delta * offset).unwrap()).unwrap();
                params.vars()[i].1.set(&moved).unwrap();
            }
            let l = objective(&forward(&cfg, &mut params, &inputs), &scale)
                .to_scalar::<f64>()
                .unwrap();
            for &i in members {
                params.vars()[i].1.set(&originals[i]).unwrap();
            }
            l
        };
        // Richardson extrapolation of two central differences cancels the h² term.
        let h = STEP;
        let wide = (at(h) - at(-h)) / (2.0 * h);
        let narrow = (at(h / 2.0) - at(-h / 2.0)) / h;
        let numeric = (4.0 * narrow - wide) / 3.0;
        let allowed = RELATIVE_TOLERANCE * predicted.abs().max(numeric.abs()) + ABSOLUTE_FLOOR;
        if (numeric - predicted).abs() > allowed {
            failures.push(format!(
                "{module}: ⟨∇L, δ⟩ {predicted:.6e} vs central difference {numeric:.6e}"
            ));
        }
    }
    assert!(failures.is_empty(), "{case}:\n{}", failures.join("\n"));
}

#[test]
fn pi3_gradients_are_the_derivative_of_the_forward() {
    check_gradients("pi3_tiny");
}

#[test]
fn pi3x_gradients_are_the_derivative_of_the_forward() {
    check_gradients("pi3x_tiny");
}

#[test]
fn geoff3d_gradients_are_the_derivative_of_the_forward() {
    check_gradients("geoff3d_tiny");
}
