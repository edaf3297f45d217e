//! VGGT's sizes: the same JSON layout as the parity fixture's `config.json` (extra descriptive
//! fields are ignored), and the preset of the released VGGT-1B.

use crate::config::{read_config_file, vit_large, DecoderConfig, EncoderConfig};
use crate::error::{ModelError, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The aggregator has the fields of Pi3's decoder (dim, heads, MLP width, register tokens,
/// RoPE base); its `depth` counts pairs of a frame and a global attention block, and its
/// registers follow a camera token.
pub type AggregatorConfig = DecoderConfig;

/// The camera head: a trunk of attention blocks over the frames' camera tokens, refined
/// `num_iterations` times.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CameraTrunkConfig {
    /// Twice the aggregator's dim (frame and global tokens side by side).
    pub dim: usize,
    pub trunk_depth: usize,
    pub num_heads: usize,
    pub mlp_hidden: usize,
    pub pose_branch_hidden: usize,
    pub num_iterations: usize,
}

/// The two DPT heads (depth and points).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct DptConfig {
    pub features: usize,
    /// Channels of the four projected token maps.
    pub out_channels: Vec<usize>,
    /// Aggregator blocks whose outputs feed the four maps.
    pub intermediate_layer_idx: Vec<usize>,
    /// Channels of the last hidden convolution.
    pub head_features_2: usize,
}

/// Every size of a VGGT network.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct VggtConfig {
    /// Model name, starting with `vggt`.
    pub model: String,
    pub encoder: EncoderConfig,
    pub aggregator: AggregatorConfig,
    pub camera_head: CameraTrunkConfig,
    pub dpt: DptConfig,
}

/// Whether a config's `model` name is a VGGT one (`vggt…`).
pub fn is_vggt_name(model: &str) -> bool {
    model.to_ascii_lowercase().starts_with("vggt")
}

impl VggtConfig {
    /// The released VGGT-1B.
    pub fn full_size() -> Self {
        let mut encoder = vit_large(3);
        encoder.mask_token = true;
        Self {
            model: "vggt".into(),
            encoder,
            aggregator: AggregatorConfig {
                dim: 1024,
                depth: 24,
                num_heads: 16,
                mlp_hidden: 4096,
                num_register_tokens: 4,
                rope_freq: 100.0,
            },
            camera_head: CameraTrunkConfig {
                dim: 2048,
                trunk_depth: 4,
                num_heads: 16,
                mlp_hidden: 8192,
                pose_branch_hidden: 1024,
                num_iterations: 4,
            },
            dpt: DptConfig {
                features: 256,
                out_channels: vec![256, 512, 1024, 1024],
                intermediate_layer_idx: vec![4, 11, 17, 23],
                head_features_2: 32,
            },
        }
    }

    /// Parse a config from JSON text; `origin` names the source in errors. The encoder keeps
    /// its `mask_token` as the reference's DINOv2 does.
    pub fn from_json(text: &str, origin: &Path) -> Result<Self> {
        let bad = |reason: String| ModelError::Config {
            path: origin.to_path_buf(),
            reason,
        };
        let mut cfg: VggtConfig = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
        cfg.encoder.mask_token = true;
        cfg.validate().map_err(bad)?;
        Ok(cfg)
    }

    /// The preset `vggt` or the path of a config JSON file.
    pub fn from_preset_or_file(spec: &str) -> Result<Self> {
        if spec == "vggt" {
            return Ok(Self::full_size());
        }
        let (text, path) = read_config_file(spec)?;
        Self::from_json(&text, path)
    }

    /// Check the sizes the code relies on, so a bad config fails with a message instead of a
    /// shape error deep in a forward pass.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if !is_vggt_name(&self.model) {
            return Err(format!(
                "model name '{}' does not start with vggt",
                self.model
            ));
        }
        let divisible = |what: &str, dim: usize, heads: usize, multiple: usize| {
            if heads == 0 || !dim.is_multiple_of(heads) || !(dim / heads).is_multiple_of(multiple) {
                return Err(format!(
                    "{what}: dim {dim} over {heads} heads must give a head dim that is a multiple of {multiple}"
                ));
            }
            Ok(())
        };
        let a = &self.aggregator;
        if self.encoder.patch_size == 0 || a.depth == 0 {
            return Err("encoder.patch_size and aggregator.depth must be at least 1".into());
        }
        divisible("encoder", self.encoder.embed_dim, self.encoder.num_heads, 1)?;
        // 2-D RoPE splits each head in two halves of cos/sin pairs.
        divisible("aggregator", a.dim, a.num_heads, 4)?;
        divisible(
            "camera_head",
            self.camera_head.dim,
            self.camera_head.num_heads,
            1,
        )?;
        if self.encoder.embed_dim != a.dim {
            return Err("encoder embed_dim must equal the aggregator dim".into());
        }
        if self.camera_head.dim != 2 * a.dim {
            return Err("camera_head.dim must be twice the aggregator dim".into());
        }
        if self.camera_head.num_iterations == 0 {
            return Err("camera_head.num_iterations must be at least 1".into());
        }
        let d = &self.dpt;
        if d.out_channels.len() != 4 || d.intermediate_layer_idx.len() != 4 {
            return Err("dpt needs 4 out_channels and 4 intermediate_layer_idx".into());
        }
        if let Some(&i) = d.intermediate_layer_idx.iter().find(|&&i| i >= a.depth) {
            return Err(format!(
                "dpt.intermediate_layer_idx: block {i} does not exist"
            ));
        }
        if d.features < 2 || !d.features.is_multiple_of(2) {
            return Err("dpt.features must be even".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_preset_is_valid_and_bad_sizes_are_named() {
        let full = VggtConfig::full_size();
        full.validate().unwrap();
        let mut c = full.clone();
        c.dpt.intermediate_layer_idx[3] = 24;
        assert!(c.validate().unwrap_err().contains("block 24"));
        let mut c = full.clone();
        c.camera_head.dim = 1024;
        assert!(c.validate().unwrap_err().contains("twice"));
        let mut c = full;
        c.aggregator.num_heads = 512;
        assert!(c.validate().unwrap_err().contains("multiple of 4"));
        assert!(is_vggt_name("VGGT_tiny") && !is_vggt_name("pi3x"));
    }
}
