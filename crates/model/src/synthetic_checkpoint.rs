//! A checkpoint file of deterministic synthetic weights for any config
//! (`geoff3d weights init`): the parameters of [`crate::params::SyntheticParams`], written as
//! a `.safetensors` file under the official state-dict names.
//!
//! No trained weights of the full-size networks may be bundled, and GeoFF3D's are not
//! published, so timing runs and the GPU check need a real file of the right size that
//! `reconstruct --weights` and `weights run` load through their ordinary path. The file is
//! written tensor by tensor, so memory holds one tensor at a time whatever the network's size.

use crate::config::ModelConfig;
use crate::error::{ModelError, Result};
use crate::family::parameter_manifest;
use crate::params::{ParamSource, SyntheticParams};
use candle_core::Device;
use std::io::{BufWriter, Write};
use std::path::Path;

/// What [`write_synthetic_checkpoint`] wrote.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CheckpointSummary {
    pub tensors: usize,
    pub parameters: usize,
    pub bytes: u64,
}

/// The safetensors header (JSON) for f32 tensors laid out back to back in manifest order,
/// padded with spaces to a multiple of 8 bytes so every tensor's data stays aligned.
fn header(manifest: &[(String, Vec<usize>)]) -> Result<Vec<u8>> {
    let mut entries = serde_json::Map::new();
    let mut offset = 0usize;
    for (name, shape) in manifest {
        let bytes = 4 * shape.iter().product::<usize>();
        entries.insert(
            name.clone(),
            serde_json::json!({
                "dtype": "F32",
                "shape": shape,
                "data_offsets": [offset, offset + bytes],
            }),
        );
        offset += bytes;
    }
    let mut text =
        serde_json::to_vec(&serde_json::Value::Object(entries)).map_err(|e| ModelError::Input {
            name: "checkpoint header".into(),
            reason: e.to_string(),
        })?;
    while text.len() % 8 != 0 {
        text.push(b' ');
    }
    Ok(text)
}

/// Writes every parameter of `cfg`'s network to `path` (f32). The file appears only once
/// complete: it is written beside `path` and renamed.
pub fn write_synthetic_checkpoint(cfg: &ModelConfig, path: &Path) -> Result<CheckpointSummary> {
    write_synthetic_manifest(&parameter_manifest(cfg)?, path)
}

/// Writes synthetic values for every (name, shape) of `manifest` to `path` (f32), in order.
pub fn write_synthetic_manifest(
    manifest: &[(String, Vec<usize>)],
    path: &Path,
) -> Result<CheckpointSummary> {
    let head = header(manifest)?;
    let io_err = |source| ModelError::Io {
        path: path.to_path_buf(),
        source,
    };
    let partial = path.with_extension("safetensors.partial");
    let file = std::fs::File::create(&partial).map_err(io_err)?;
    let mut out = BufWriter::with_capacity(1 << 22, file);
    out.write_all(&(head.len() as u64).to_le_bytes())
        .map_err(io_err)?;
    out.write_all(&head).map_err(io_err)?;
    let mut source = SyntheticParams {
        device: Device::Cpu,
    };
    let mut parameters = 0usize;
    for (name, shape) in manifest {
        let values: Vec<f32> = source
            .get(name, shape)?
            .flatten_all()
            .and_then(|t| t.to_vec1())
            .map_err(|source| ModelError::Tensor {
                context: format!("synthetic parameter {name}"),
                source,
            })?;
        parameters += values.len();
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        out.write_all(&bytes).map_err(io_err)?;
    }
    let file = out.into_inner().map_err(|e| io_err(e.into_error()))?;
    file.sync_all().map_err(io_err)?;
    drop(file);
    std::fs::rename(&partial, path).map_err(io_err)?;
    Ok(CheckpointSummary {
        tensors: manifest.len(),
        parameters,
        bytes: 8 + head.len() as u64 + 4 * parameters as u64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::network::Network;
    use crate::params::{CheckpointSource, Params, WeightFile};

    fn tiny() -> ModelConfig {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/fixtures/model");
        ModelConfig::from_preset_or_file(root.join("pi3x_tiny/config.json").to_str().unwrap())
            .unwrap()
    }

    #[test]
    fn the_file_loads_as_the_synthetic_network_and_holds_the_same_values() {
        let cfg = tiny();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.safetensors");
        let summary = write_synthetic_checkpoint(&cfg, &path).unwrap();
        assert_eq!(std::fs::metadata(&path).unwrap().len(), summary.bytes);
        assert!(!path.with_extension("safetensors.partial").exists());

        let file = WeightFile::open(&path).unwrap();
        let mut loader = CheckpointSource::new(&file, &Device::Cpu);
        Network::load(&cfg, &mut Params::new(&mut loader), &Device::Cpu).unwrap();
        let report = loader.finish();
        assert!(report.missing.is_empty() && report.unexpected.is_empty());
        assert_eq!(file.entries().len(), summary.tensors);

        let mut synthetic = SyntheticParams {
            device: Device::Cpu,
        };
        for entry in file.entries() {
            let stored: Vec<f32> = file
                .load(&entry.name, &Device::Cpu)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            let want: Vec<f32> = synthetic
                .get(&entry.name, &entry.shape)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            assert_eq!(stored, want, "{}", entry.name);
        }
    }

    #[test]
    fn an_unwritable_destination_names_the_file() {
        let err = write_synthetic_checkpoint(&tiny(), Path::new("/nonexistent/dir/w.safetensors"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("/nonexistent/dir/w.safetensors"), "{err}");
    }
}
