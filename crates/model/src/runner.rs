//! Loading a network from a checkpoint, and the tensor-level runner behind
//! `geoff3d weights run`: inputs and outputs named as in the parity fixtures.

use crate::config::ModelConfig;
use crate::error::{ModelError, Result};
use crate::network::{Inputs, Network};
use crate::params::{CheckpointSource, LoadReport, Params, WeightFile};
use crate::precision::Precision;
use crate::trace::Trace;
use candle_core::{DType, Device, Tensor};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Checkpoint keys a network may leave unused without it being a problem: none of the
/// released checkpoints carry other keys, and the prior branches are always built.
fn is_harmless_unused(name: &str) -> bool {
    name == "encoder.mask_token" || name == "depth_encoder.mask_token"
}

/// Build a network with `build`, asking an open checkpoint for its parameters in `precision`.
/// Fails, naming them, when parameters are missing or mis-shaped; the unused file tensors
/// that `harmless` does not excuse are logged and returned in the report.
pub fn build_from_file<T>(
    file: &WeightFile,
    device: &Device,
    precision: Precision,
    harmless: fn(&str) -> bool,
    build: impl FnOnce(&mut Params) -> Result<T>,
) -> Result<(T, LoadReport)> {
    let mut src = CheckpointSource::new(file, device);
    let net = build(&mut Params::with_precision(&mut src, precision))?;
    let mut report = src.finish();
    if !report.missing.is_empty() || !report.mismatched.is_empty() {
        return Err(ModelError::Weights {
            path: file.path().to_path_buf(),
            missing: report.missing,
            mismatched: report.mismatched,
        });
    }
    report.unexpected.retain(|n| !harmless(n));
    for name in &report.unexpected {
        tracing::warn!("{}: unused tensor {name}", file.path().display());
    }
    Ok((net, report))
}

/// Build `cfg`'s network from an open checkpoint, its matrix products in `precision`.
pub fn network_from_file(
    cfg: &ModelConfig,
    file: &WeightFile,
    device: &Device,
    precision: Precision,
) -> Result<(Network, LoadReport)> {
    build_from_file(file, device, precision, is_harmless_unused, |p| {
        Network::load(cfg, p, device)
    })
}

/// Build `cfg`'s f32 network from a checkpoint path (safetensors or `.pth`).
pub fn load_network(
    cfg: &ModelConfig,
    weights: &Path,
    device: &Device,
) -> Result<(Network, LoadReport)> {
    load_network_in(cfg, weights, device, Precision::F32)
}

/// Build `cfg`'s network from a checkpoint path, its matrix products in `precision`.
pub fn load_network_in(
    cfg: &ModelConfig,
    weights: &Path,
    device: &Device,
    precision: Precision,
) -> Result<(Network, LoadReport)> {
    let file = WeightFile::open(weights)?;
    network_from_file(cfg, &file, device, precision)
}

fn mask(named: &HashMap<String, Tensor>, key: &str) -> Result<Option<Vec<bool>>> {
    match named.get(key) {
        None => Ok(None),
        Some(t) => {
            let v: Vec<f32> = t
                .to_dtype(DType::F32)
                .and_then(|t| t.flatten_all())
                .and_then(|t| t.to_vec1())
                .map_err(|e| ModelError::Input {
                    name: key.into(),
                    reason: e.to_string(),
                })?;
            Ok(Some(v.iter().map(|&x| x != 0.0).collect()))
        }
    }
}

/// Inputs from tensors named as in the fixtures: `imgs`, `intrinsics`, `depths`, `poses_c2w`,
/// `world_translations`, `world_rotations` and the `mask_*` (B, N) masks.
pub fn inputs_from_named(named: &HashMap<String, Tensor>) -> Result<Inputs> {
    let f32_of = |key: &str| -> Result<Option<Tensor>> {
        named
            .get(key)
            .map(|t| {
                t.to_dtype(DType::F32).map_err(|e| ModelError::Input {
                    name: key.into(),
                    reason: e.to_string(),
                })
            })
            .transpose()
    };
    let imgs = f32_of("imgs")?.ok_or_else(|| ModelError::Input {
        name: "imgs".into(),
        reason: "missing".into(),
    })?;
    Ok(Inputs {
        imgs,
        intrinsics: f32_of("intrinsics")?,
        depths: f32_of("depths")?,
        poses_c2w: f32_of("poses_c2w")?,
        world_translations: f32_of("world_translations")?,
        world_rotations: f32_of("world_rotations")?,
        mask_depth: mask(named, "mask_depth")?,
        mask_ray: mask(named, "mask_ray")?,
        mask_pose: mask(named, "mask_pose")?,
        mask_world_translation: mask(named, "mask_world_translation")?,
        mask_world_rotation: mask(named, "mask_world_rotation")?,
    })
}

/// One forward pass; returns the final outputs and every recorded intermediate.
pub fn run_traced(net: &Network, inputs: &Inputs) -> Result<BTreeMap<String, Tensor>> {
    let mut trace = Trace::recording();
    let outputs = net.forward(inputs, &mut trace)?;
    let mut all = trace.into_tensors();
    all.extend(outputs);
    Ok(all)
}

/// Read inputs from a safetensors file.
pub fn read_inputs(path: &Path, device: &Device) -> Result<Inputs> {
    let named =
        candle_core::safetensors::load(path, device).map_err(|e| ModelError::WeightFile {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
    inputs_from_named(&named)
}

/// Write tensors to a safetensors file (contiguous, on the CPU).
pub fn write_outputs(path: &Path, tensors: &BTreeMap<String, Tensor>) -> Result<()> {
    let mut out = HashMap::new();
    for (k, t) in tensors {
        let t = t
            .to_device(&Device::Cpu)
            .and_then(|t| t.contiguous())
            .map_err(|e| ModelError::Input {
                name: k.clone(),
                reason: e.to_string(),
            })?;
        out.insert(k.clone(), t);
    }
    candle_core::safetensors::save(&out, path).map_err(|e| ModelError::WeightFile {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}
