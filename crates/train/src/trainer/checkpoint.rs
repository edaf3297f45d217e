//! Checkpoints of a training run: the weights as a `.safetensors` file under the network's own
//! names (loadable by `reconstruct --predictor geoff3d --weights`), the optimiser's moments
//! beside it, and `state.json` with the step. Each file is written to a temporary name and
//! renamed, so an interrupted write never leaves a half checkpoint.

use crate::error::{Result, TrainError};
use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub const WEIGHTS_FILE: &str = "checkpoint-last.safetensors";
pub const OPTIMIZER_FILE: &str = "optimizer-last.safetensors";
pub const STATE_FILE: &str = "state.json";
/// The weights before the first step of a run started from the constructor's initialisation
/// (the "untrained" network of the same seed; with `--init` the start is that file).
pub const INITIAL_WEIGHTS_FILE: &str = "checkpoint-initial.safetensors";

/// What a run needs to continue besides the tensors.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RunState {
    /// Optimiser steps done.
    pub step: u64,
    /// AdamW's step count (equal to `step`).
    pub adamw_step: u64,
}

fn data_error(path: &Path, reason: impl std::fmt::Display) -> TrainError {
    TrainError::Data {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

/// Writes the weights alone (the initial network).
pub fn save_weights(path: &Path, weights: &[(String, Tensor)]) -> Result<()> {
    let weights: HashMap<String, Tensor> = weights.iter().cloned().collect();
    save_atomic(&weights, path)
}

fn save_atomic(tensors: &HashMap<String, Tensor>, path: &Path) -> Result<()> {
    let tmp = path.with_extension("safetensors.partial");
    candle_core::safetensors::save(tensors, &tmp).map_err(|e| data_error(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| data_error(path, e))
}

/// Writes weights, moments and state into `dir`.
pub fn save(
    dir: &Path,
    weights: &[(String, Tensor)],
    moments: &[(String, Tensor, Tensor)],
    state: &RunState,
) -> Result<()> {
    let weights: HashMap<String, Tensor> = weights.iter().cloned().collect();
    save_atomic(&weights, &dir.join(WEIGHTS_FILE))?;
    let mut opt = HashMap::new();
    for (name, m, v) in moments {
        opt.insert(format!("exp_avg.{name}"), m.clone());
        opt.insert(format!("exp_avg_sq.{name}"), v.clone());
    }
    save_atomic(&opt, &dir.join(OPTIMIZER_FILE))?;
    let path = dir.join(STATE_FILE);
    let tmp = path.with_extension("json.partial");
    let text = serde_json::to_string_pretty(state).map_err(|e| data_error(&path, e))?;
    std::fs::write(&tmp, text).map_err(|e| data_error(&tmp, e))?;
    std::fs::rename(&tmp, &path).map_err(|e| data_error(&path, e))
}

/// A saved run: the paths of its weights, its moments by parameter name, its state.
pub struct Saved {
    pub weights: PathBuf,
    pub moments: HashMap<String, (Tensor, Tensor)>,
    pub state: RunState,
}

/// Reads the checkpoint of `dir`.
pub fn load(dir: &Path, device: &Device) -> Result<Saved> {
    let state_path = dir.join(STATE_FILE);
    let text = std::fs::read_to_string(&state_path)
        .map_err(|e| data_error(&state_path, format!("cannot resume: {e}")))?;
    let state: RunState = serde_json::from_str(&text)
        .map_err(|e| data_error(&state_path, format!("not a run state: {e}")))?;
    let opt_path = dir.join(OPTIMIZER_FILE);
    let opt =
        candle_core::safetensors::load(&opt_path, device).map_err(|e| data_error(&opt_path, e))?;
    let mut moments = HashMap::new();
    for (key, m) in &opt {
        if let Some(name) = key.strip_prefix("exp_avg.") {
            let v = opt
                .get(&format!("exp_avg_sq.{name}"))
                .ok_or_else(|| data_error(&opt_path, format!("exp_avg_sq.{name} missing")))?;
            moments.insert(name.to_string(), (m.clone(), v.clone()));
        }
    }
    Ok(Saved {
        weights: dir.join(WEIGHTS_FILE),
        moments,
        state,
    })
}
