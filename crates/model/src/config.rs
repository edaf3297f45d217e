//! Network sizes. The same structs read the parity fixtures' `config.json` (extra descriptive
//! fields are ignored) and describe the full released models through presets.

use crate::error::{ModelError, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Which of the three networks a config describes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// Pi3: linear heads, no priors, arbitrary scale.
    Pi3,
    /// Pi3X: conv heads, metric branch, ray/depth/pose priors.
    Pi3x,
    /// GeoFF3D: Pi3X trunk and conv heads with world translation/rotation priors.
    Geoff3d,
}

impl Variant {
    /// The variant named by a model name such as `pi3x_tiny` or `geoff3d`.
    pub fn from_model_name(name: &str) -> Option<Variant> {
        let lower = name.to_ascii_lowercase();
        if lower.starts_with("pi3x") {
            Some(Variant::Pi3x)
        } else if lower.starts_with("geoff3d") {
            Some(Variant::Geoff3d)
        } else if lower.starts_with("pi3") {
            Some(Variant::Pi3)
        } else {
            None
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Variant::Pi3 => "pi3",
            Variant::Pi3x => "pi3x",
            Variant::Geoff3d => "geoff3d",
        }
    }
}

fn default_in_chans() -> usize {
    3
}

/// A DINOv2 ViT with registers (the image encoder, or the depth encoder with 2 channels).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EncoderConfig {
    pub embed_dim: usize,
    pub depth: usize,
    pub num_heads: usize,
    pub mlp_hidden: usize,
    pub num_registers: usize,
    pub patch_size: usize,
    /// Grid of the stored position embedding (37×37 for 518-pixel training).
    pub pos_embed_grid: [usize; 2],
    #[serde(default = "default_in_chans")]
    pub in_chans: usize,
    /// The checkpoint keeps DINOv2's `mask_token` (VGGT's does; it is unused at inference).
    #[serde(default)]
    pub mask_token: bool,
}

/// The patch embedding of the ray prior.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RayEmbedConfig {
    pub in_chans: usize,
    pub embed_dim: usize,
    pub patch_size: usize,
}

/// The alternating frame/global decoder.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct DecoderConfig {
    pub dim: usize,
    pub depth: usize,
    pub num_heads: usize,
    pub mlp_hidden: usize,
    pub num_register_tokens: usize,
    pub rope_freq: f64,
}

/// Pi3X pose-injection blocks.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PoseInjectConfig {
    pub after_blocks: Vec<usize>,
    pub dim: usize,
    pub num_heads: usize,
    pub mlp_hidden: usize,
    #[serde(default = "default_prope_base")]
    pub prope_freq_base: f64,
}

fn default_prope_base() -> f64 {
    100.0
}

/// A head decoder (`point_decoder`, `conf_decoder`, `camera_decoder`): frame attention only.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct HeadDecoderConfig {
    pub in_dim: usize,
    pub dim: usize,
    pub depth: usize,
    pub num_heads: usize,
    pub mlp_hidden: usize,
    pub out_dim: usize,
}

/// The MoGe-style upsampling conv head of Pi3X and GeoFF3D.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ConvHeadConfig {
    pub dim_proj: usize,
    pub dim_upsample: Vec<usize>,
    pub num_res_blocks: usize,
    pub last_conv_channels: usize,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CameraHeadConfig {
    pub dim: usize,
    pub num_res_conv_blocks: usize,
}

/// Pi3X metric-scale branch (cross-attention only decoder).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MetricDecoderConfig {
    pub in_dim: usize,
    pub dim: usize,
    pub depth: usize,
    pub num_heads: usize,
    pub mlp_hidden: usize,
    pub out_dim: usize,
}

/// GeoFF3D world translation / rotation MLP (in → hidden → GELU → out).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct WorldMlpConfig {
    pub in_dim: usize,
    pub hidden_dim: usize,
    pub out_dim: usize,
}

/// Every size of one network.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Model name; its prefix (`pi3`, `pi3x`, `geoff3d`) gives the variant.
    pub model: String,
    pub encoder: EncoderConfig,
    #[serde(default)]
    pub depth_encoder: Option<EncoderConfig>,
    #[serde(default)]
    pub ray_embed: Option<RayEmbedConfig>,
    pub decoder: DecoderConfig,
    #[serde(default)]
    pub pose_inject: Option<PoseInjectConfig>,
    pub point_decoder: HeadDecoderConfig,
    pub conf_decoder: HeadDecoderConfig,
    pub camera_decoder: HeadDecoderConfig,
    #[serde(default)]
    pub conv_head: Option<ConvHeadConfig>,
    #[serde(default)]
    pub point_head_dim_out: Option<Vec<usize>>,
    #[serde(default)]
    pub conf_head_dim_out: Option<Vec<usize>>,
    pub camera_head: CameraHeadConfig,
    #[serde(default)]
    pub metric_decoder: Option<MetricDecoderConfig>,
    #[serde(default)]
    pub world_translation_encoder: Option<WorldMlpConfig>,
    #[serde(default)]
    pub world_rotation_encoder: Option<WorldMlpConfig>,
}

impl ModelConfig {
    pub fn variant(&self) -> Variant {
        // Validated at load time; presets always carry a known name.
        Variant::from_model_name(&self.model).unwrap_or(Variant::Pi3)
    }

    /// Parse a config from JSON text; `origin` names the source in errors.
    pub fn from_json(text: &str, origin: &Path) -> Result<Self> {
        let cfg: ModelConfig = serde_json::from_str(text).map_err(|e| ModelError::Config {
            path: origin.to_path_buf(),
            reason: e.to_string(),
        })?;
        cfg.validate().map_err(|reason| ModelError::Config {
            path: origin.to_path_buf(),
            reason,
        })?;
        Ok(cfg)
    }

    /// A preset name (`pi3`, `pi3x`, `geoff3d`) or the path of a config JSON file.
    pub fn from_preset_or_file(spec: &str) -> Result<Self> {
        if let Some(cfg) = Self::preset(spec) {
            return Ok(cfg);
        }
        let (text, path) = read_config_file(spec)?;
        Self::from_json(&text, path)
    }

    /// The full released models.
    pub fn preset(name: &str) -> Option<Self> {
        let variant = match name {
            "pi3" => Variant::Pi3,
            "pi3x" => Variant::Pi3x,
            "geoff3d" => Variant::Geoff3d,
            _ => return None,
        };
        Some(full_size(variant))
    }

    /// Check the sizes that the code relies on, so a bad config fails with a message instead of
    /// a shape error deep in a forward pass.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let variant = Variant::from_model_name(&self.model).ok_or_else(|| {
            format!(
                "model name '{}' does not start with pi3, pi3x or geoff3d",
                self.model
            )
        })?;
        let heads = |what: &str, dim: usize, heads: usize| -> std::result::Result<(), String> {
            if heads == 0 || !dim.is_multiple_of(heads) {
                return Err(format!(
                    "{what}: dim {dim} is not divisible by {heads} heads"
                ));
            }
            if !(dim / heads).is_multiple_of(4) {
                return Err(format!(
                    "{what}: head dim {} must be a multiple of 4 for 2-D RoPE",
                    dim / heads
                ));
            }
            Ok(())
        };
        heads("encoder", self.encoder.embed_dim, self.encoder.num_heads)?;
        heads("decoder", self.decoder.dim, self.decoder.num_heads)?;
        for (what, d) in [
            ("point_decoder", &self.point_decoder),
            ("conf_decoder", &self.conf_decoder),
            ("camera_decoder", &self.camera_decoder),
        ] {
            heads(what, d.dim, d.num_heads)?;
            if d.in_dim != 2 * self.decoder.dim {
                return Err(format!(
                    "{what}: in_dim {} must be twice the decoder dim {}",
                    d.in_dim, self.decoder.dim
                ));
            }
        }
        if self.encoder.embed_dim != self.decoder.dim {
            return Err("encoder embed_dim must equal decoder dim".into());
        }
        if self.decoder.depth < 2 {
            return Err(
                "decoder depth must be at least 2 (its output joins the last two blocks)".into(),
            );
        }
        if self.camera_head.dim != self.camera_decoder.out_dim {
            return Err("camera_head.dim must equal camera_decoder.out_dim".into());
        }
        if variant != Variant::Pi3 {
            let conv = self
                .conv_head
                .as_ref()
                .ok_or("conv_head is required for pi3x and geoff3d")?;
            if conv.dim_upsample.len() != 3 {
                return Err("conv_head.dim_upsample must have 3 stages (×8 upsampling)".into());
            }
            if conv.dim_upsample.iter().any(|&c| 2 * c < 32) {
                return Err(
                    "conv_head stage widths must be at least 16 (GroupNorm groups = 2·C/32)".into(),
                );
            }
            if self.point_head_dim_out.as_deref() != Some(&[2, 1])
                || self.conf_head_dim_out.as_deref() != Some(&[1])
            {
                return Err("point_head_dim_out must be [2, 1] and conf_head_dim_out [1]".into());
            }
            let enc = self
                .depth_encoder
                .as_ref()
                .ok_or("depth_encoder is required for pi3x and geoff3d")?;
            heads("depth_encoder", enc.embed_dim, enc.num_heads)?;
            self.ray_embed
                .as_ref()
                .ok_or("ray_embed is required for pi3x and geoff3d")?;
        }
        if variant == Variant::Pi3x {
            let pose = self
                .pose_inject
                .as_ref()
                .ok_or("pose_inject is required for pi3x")?;
            heads("pose_inject", pose.dim, pose.num_heads)?;
            if !(pose.dim / pose.num_heads).is_multiple_of(8) {
                return Err(
                    "pose_inject head dim must be a multiple of 8 (PRoPE split D/2 | D/4 | D/4)"
                        .into(),
                );
            }
            if let Some(&b) = pose.after_blocks.iter().find(|&&b| b >= self.decoder.depth) {
                return Err(format!(
                    "pose_inject.after_blocks: block {b} does not exist"
                ));
            }
            let metric = self
                .metric_decoder
                .as_ref()
                .ok_or("metric_decoder is required for pi3x")?;
            heads("metric_decoder", metric.dim, metric.num_heads)?;
        }
        if variant == Variant::Geoff3d {
            for (what, mlp) in [
                ("world_translation_encoder", &self.world_translation_encoder),
                ("world_rotation_encoder", &self.world_rotation_encoder),
            ] {
                let mlp = mlp
                    .as_ref()
                    .ok_or(format!("{what} is required for geoff3d"))?;
                if mlp.out_dim != self.decoder.dim {
                    return Err(format!("{what}.out_dim must equal the decoder dim"));
                }
            }
        }
        Ok(())
    }
}

/// The text of the config file `spec` names (not a preset): an unknown preset when no such file
/// exists, an I/O error naming it when it cannot be read.
pub(crate) fn read_config_file(spec: &str) -> Result<(String, &Path)> {
    let path = Path::new(spec);
    if !path.exists() {
        return Err(ModelError::UnknownPreset(spec.to_string()));
    }
    let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    Ok((text, path))
}

/// DINOv2 ViT-L/14 with 4 registers, as the released checkpoints build it.
pub(crate) fn vit_large(in_chans: usize) -> EncoderConfig {
    EncoderConfig {
        embed_dim: 1024,
        depth: 24,
        num_heads: 16,
        mlp_hidden: 4096,
        num_registers: 4,
        patch_size: 14,
        pos_embed_grid: [37, 37],
        in_chans,
        mask_token: false,
    }
}

fn head_decoder(out_dim: usize) -> HeadDecoderConfig {
    HeadDecoderConfig {
        in_dim: 2048,
        dim: 1024,
        depth: 5,
        num_heads: 16,
        mlp_hidden: 4096,
        out_dim,
    }
}

/// Sizes of the released checkpoints (see the architecture report).
fn full_size(variant: Variant) -> ModelConfig {
    let conv = variant != Variant::Pi3;
    ModelConfig {
        model: variant.name().to_string(),
        encoder: vit_large(3),
        depth_encoder: conv.then(|| vit_large(2)),
        ray_embed: conv.then_some(RayEmbedConfig {
            in_chans: 2,
            embed_dim: 1024,
            patch_size: 14,
        }),
        decoder: DecoderConfig {
            dim: 1024,
            depth: 36,
            num_heads: 16,
            mlp_hidden: 4096,
            num_register_tokens: 5,
            rope_freq: 100.0,
        },
        pose_inject: (variant == Variant::Pi3x).then(|| PoseInjectConfig {
            after_blocks: vec![1, 9, 17, 25, 33],
            dim: 1024,
            num_heads: 16,
            mlp_hidden: 4096,
            prope_freq_base: 100.0,
        }),
        point_decoder: head_decoder(1024),
        conf_decoder: head_decoder(1024),
        camera_decoder: head_decoder(512),
        conv_head: conv.then(|| ConvHeadConfig {
            dim_proj: 1024,
            dim_upsample: vec![256, 128, 64],
            num_res_blocks: 2,
            last_conv_channels: 32,
        }),
        point_head_dim_out: conv.then(|| vec![2, 1]),
        conf_head_dim_out: conv.then(|| vec![1]),
        camera_head: CameraHeadConfig {
            dim: 512,
            num_res_conv_blocks: 2,
        },
        metric_decoder: (variant == Variant::Pi3x).then_some(MetricDecoderConfig {
            in_dim: 2048,
            dim: 512,
            depth: 5,
            num_heads: 8,
            mlp_hidden: 2048,
            out_dim: 512,
        }),
        world_translation_encoder: (variant == Variant::Geoff3d).then_some(WorldMlpConfig {
            in_dim: 3,
            hidden_dim: 256,
            out_dim: 1024,
        }),
        world_rotation_encoder: (variant == Variant::Geoff3d).then_some(WorldMlpConfig {
            in_dim: 6,
            hidden_dim: 256,
            out_dim: 1024,
        }),
    }
}
