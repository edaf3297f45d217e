//! GeoFF3D, Pi3X and Pi3 in candle.
//!
//! One configurable implementation ([`network::Network`]) of the shared trunk (DINOv2 encoder
//! with registers, alternating frame/global decoder with 2-D RoPE) and the heads of each
//! variant, loaded by the official state-dict names from safetensors or `.pth` checkpoints.
//! Sizes come from a [`config::ModelConfig`]: the parity fixtures' `config.json` or the presets of
//! the released models.

pub mod attention;
pub mod autograd;
pub mod bf16_round;
pub mod bilinear_cpu;
pub mod blocks;
pub mod compare;
pub mod config;
pub mod conv3x3_cpu;
#[cfg(target_arch = "x86_64")]
pub mod conv3x3_direct;
pub mod cpu_map;
pub mod device;
pub mod error;
pub mod family;
pub mod fused_attention;
pub mod gelu;
pub mod heads;
pub mod inspect;
pub mod layers;
pub mod linear_cpu;
pub mod mapped_safetensors;
pub mod network;
pub mod params;
pub mod pose_inject;
pub mod posembed;
pub mod precision;
pub mod predictor;
pub mod preprocess;
pub mod priors;
pub mod recompute;
pub mod resample;
pub mod rope;
pub mod runner;
pub mod so3_projection;
pub mod synthetic_checkpoint;
pub mod trace;
pub mod vggt;
pub mod vit;

pub use config::{ModelConfig, Variant};
pub use error::{ModelError, Result};
pub use network::{Inputs, Network, Outputs};
pub use precision::Precision;
pub use trace::Trace;
