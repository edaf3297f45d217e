//! The criterion on named tensors, with the key names of the loss fixtures
//! (`fixtures/train/README.md`): inputs `gt.*` with `pred.*` (the loss vocabulary) and/or
//! `model.*` (the network's outputs); outputs `loss.*`, `weight.*`, `part.*`, `grad.pred.*`,
//! `grad.model.*`. `geoff3d train loss` and the parity tests both go through here.

use super::inputs::{named_group, GroundTruth, NetworkOutputs, Predictions};
use super::inputs::{NETWORK_OUTPUT_NAMES, PREDICTION_NAMES};
use super::{scale_by_views, Criterion, LossReport, Stage, TERMS};
use crate::error::{Result, TrainError};
use candle_core::{Tensor, Var};
use std::collections::HashMap;

/// Inputs that no loss reads but that a fixture or a network provides; their gradient is zero.
const UNUSED_PREDICTIONS: [&str; 2] = ["depth_along_ray", "conf"];
const UNUSED_NETWORK_OUTPUTS: [&str; 1] = ["conf"];

/// Named outputs, in a fixed order (scalars first, then gradients).
#[derive(Debug)]
pub struct NamedEvaluation {
    pub outputs: Vec<(String, Tensor)>,
}

impl NamedEvaluation {
    /// The output named `key`.
    pub fn get(&self, key: &str) -> Option<&Tensor> {
        self.outputs.iter().find(|(k, _)| k == key).map(|(_, t)| t)
    }
}

/// Makes every listed tensor a trainable leaf.
fn leaves<const K: usize>(tensors: [Tensor; K]) -> Result<[Var; K]> {
    let vars: Vec<Var> = tensors
        .iter()
        .map(Var::from_tensor)
        .collect::<candle_core::Result<_>>()?;
    Ok(vars.try_into().expect("one leaf per tensor"))
}

/// Gradients of `loss` w.r.t. the leaves (named `grad.<prefix>.<name>`), plus zeros for the
/// present-but-unused inputs.
fn gradients(
    loss: &Tensor,
    prefix: &str,
    names: &[&str],
    vars: &[Var],
    unused: &[&str],
    tensors: &HashMap<String, Tensor>,
) -> Result<Vec<(String, Tensor)>> {
    let grads = loss.backward()?;
    let mut out = Vec::new();
    for (name, var) in names.iter().zip(vars) {
        let g = match grads.get(var.as_tensor()) {
            Some(g) => g.clone(),
            None => var.as_tensor().zeros_like()?,
        };
        out.push((format!("grad.{prefix}.{name}"), g));
    }
    for name in unused {
        if let Some(t) = tensors.get(&format!("{prefix}.{name}")) {
            out.push((format!("grad.{prefix}.{name}"), t.zeros_like()?));
        }
    }
    Ok(out)
}

fn report_outputs(report: &LossReport, views: usize) -> Result<Vec<(String, Tensor)>> {
    let mut out = vec![
        ("loss.total".to_string(), report.total.detach()),
        (
            "loss.total_x_2_over_n".to_string(),
            scale_by_views(&report.total, views)?.detach(),
        ),
    ];
    for (name, t) in TERMS.iter().zip(&report.terms) {
        out.push((format!("loss.{name}"), t.detach()));
    }
    for part in &report.parts {
        out.push((part.key(), part.value.detach()));
    }
    Ok(out)
}

/// Evaluates the stage's criterion on named tensors: from `pred.*` leaves when present, and from
/// `model.*` leaves through the wrapper's conversion when present (`loss.total_model_level`).
pub fn evaluate_named(stage: Stage, tensors: &HashMap<String, Tensor>) -> Result<NamedEvaluation> {
    let gt = GroundTruth::from_named(tensors)?;
    let shape = gt.shape();
    let criterion = Criterion::for_stage(stage);
    let device = gt.mask.device().clone();
    let mut outputs = Vec::new();
    for (name, w) in TERMS.iter().zip(criterion.weights) {
        outputs.push((format!("weight.{name}"), Tensor::new(w, &device)?));
    }
    let has = |prefix: &str| tensors.keys().any(|k| k.starts_with(prefix));
    if !has("pred.") && !has("model.") {
        return Err(TrainError::MissingTensor(
            "pred.* or model.* (predictions to score)".to_string(),
        ));
    }
    let mut scalars_written = false;
    if has("pred.") {
        let vars = leaves(named_group(tensors, "pred", &PREDICTION_NAMES, shape)?)?;
        let pred = Predictions::from_ordered(vars.clone().map(|v| v.as_tensor().clone()));
        let report = criterion.evaluate(&gt, &pred)?;
        outputs.extend(report_outputs(&report, shape.views)?);
        scalars_written = true;
        outputs.extend(gradients(
            &report.total,
            "pred",
            &PREDICTION_NAMES,
            &vars,
            &UNUSED_PREDICTIONS,
            tensors,
        )?);
    }
    if has("model.") {
        let vars = leaves(named_group(tensors, "model", &NETWORK_OUTPUT_NAMES, shape)?)?;
        let network = NetworkOutputs::from_ordered(vars.clone().map(|v| v.as_tensor().clone()));
        let report = criterion.evaluate(&gt, &network.to_predictions()?)?;
        if !scalars_written {
            outputs.extend(report_outputs(&report, shape.views)?);
        }
        outputs.push(("loss.total_model_level".to_string(), report.total.detach()));
        outputs.extend(gradients(
            &report.total,
            "model",
            &NETWORK_OUTPUT_NAMES,
            &vars,
            &UNUSED_NETWORK_OUTPUTS,
            tensors,
        )?);
    }
    Ok(NamedEvaluation { outputs })
}
