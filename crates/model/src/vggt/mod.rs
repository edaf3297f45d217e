//! VGGT (Wang et al. 2025, facebookresearch/vggt, the released VGGT-1B) on the runtime of the
//! Pi3 family: the DINOv2 encoder, pre-norm attention blocks with 2-D RoPE, the fused CPU
//! attention and the precisions are shared. It takes images only (no priors) and predicts per
//! frame a pose encoding (camera from world, field of view), depth with confidence and a
//! point map with confidence in the first camera's frame, up to an unknown scale.
//!
//! Left out: the tracking head (query-point tracks), which SLRF does not use; a checkpoint's
//! `track_head.*` tensors are reported as unused and not loaded.

pub mod aggregator;
pub mod camera_head;
pub mod config;
pub mod dpt;
pub mod network;
pub mod pose_encoding;
pub mod predictor;

pub use config::VggtConfig;
pub use network::{Heads, Vggt};
