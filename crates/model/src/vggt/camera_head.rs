//! VGGT's camera head: the frames' camera tokens (from the last block pair) refined
//! iteratively. Each iteration embeds the current pose encoding (a learned empty encoding at
//! first), modulates the normalised tokens with it (shift, scale, gate, as DiT's adaLN), runs
//! a trunk of attention blocks across the frames and adds a predicted update to the encoding.
//! The encoding is translation (3), quaternion (4, scalar last) and field of view (2, ReLU).

use crate::blocks::{BlockOptions, RopeBlock};
use crate::error::{ModelError, Result};
use crate::layers::{layer_norm, linear, LayerNorm, Linear, Mlp, LN_EPS, TORCH_LN_EPS};
use crate::params::Params;
use crate::trace::Trace;
use crate::vggt::config::CameraTrunkConfig;
use candle_core::{Device, Module, Tensor, D};

/// The trunk's blocks: LayerScale, no q/k norms or RoPE, PyTorch's default LayerNorm eps.
const TRUNK_BLOCK: BlockOptions = BlockOptions {
    qk_norm: false,
    layer_scale: true,
    norm_eps: TORCH_LN_EPS,
    qk_norm_before_proj: true,
};

/// Values of the pose encoding.
pub const POSE_ENCODING_DIM: usize = 9;

pub struct CameraHead {
    cfg: CameraTrunkConfig,
    /// (1, 1, 9)
    empty_pose_tokens: Tensor,
    trunk: Vec<RopeBlock>,
    token_norm: LayerNorm,
    trunk_norm: LayerNorm,
    embed_pose: Linear,
    modulation: Linear,
    /// LayerNorm without affine parameters (eps 1e-6).
    adaln_norm: LayerNorm,
    pose_branch: Mlp,
}

impl CameraHead {
    pub fn load(p: &mut Params, cfg: &CameraTrunkConfig, device: &Device) -> Result<Self> {
        let d = cfg.dim;
        let empty_pose_tokens = p.get("empty_pose_tokens", &[1, 1, POSE_ENCODING_DIM])?;
        let trunk = (0..cfg.trunk_depth)
            .map(|i| {
                RopeBlock::load(
                    &mut p.pp("trunk").pp(i),
                    d,
                    cfg.num_heads,
                    cfg.mlp_hidden,
                    TRUNK_BLOCK,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let token_norm = layer_norm(p, "token_norm", d, TORCH_LN_EPS)?;
        let trunk_norm = layer_norm(p, "trunk_norm", d, TORCH_LN_EPS)?;
        let embed_pose = linear(p, "embed_pose", POSE_ENCODING_DIM, d)?;
        let modulation = linear(&mut p.pp("poseLN_modulation"), "1", d, 3 * d)?;
        let adaln_norm = LayerNorm::new(
            Tensor::ones(d, candle_core::DType::F32, device)?,
            Tensor::zeros(d, candle_core::DType::F32, device)?,
            LN_EPS,
        );
        let pose_branch = Mlp::load(
            p,
            "pose_branch",
            d,
            cfg.pose_branch_hidden,
            POSE_ENCODING_DIM,
        )?;
        Ok(Self {
            cfg: cfg.clone(),
            empty_pose_tokens,
            trunk,
            token_norm,
            trunk_norm,
            embed_pose,
            modulation,
            adaln_norm,
            pose_branch,
        })
    }

    /// `last` (B, S, P, 2C), the last block pair's output → the activated pose encoding
    /// (B, S, 9) of the last iteration.
    pub fn forward(&self, last: &Tensor, trace: &mut Trace) -> Result<Tensor> {
        let (b, s, _, d) = last.dims4()?;
        let tokens = self
            .token_norm
            .forward(&last.narrow(2, 0, 1)?.squeeze(2)?.contiguous()?)?;
        trace.put("camera_head.pose_tokens", || Ok(tokens.clone()))?;
        let normed = self.adaln_norm.forward(&tokens)?;
        let mut encoding: Option<Tensor> = None;
        let mut activated = None;
        for k in 0..self.cfg.num_iterations {
            let input = match &encoding {
                None => self
                    .empty_pose_tokens
                    .broadcast_as((b, s, POSE_ENCODING_DIM))?
                    .contiguous()?,
                Some(e) => e.clone(),
            };
            let m = self
                .modulation
                .forward(&self.embed_pose.forward(&input)?.silu()?)?;
            let (shift, scale, gate) = (
                m.narrow(D::Minus1, 0, d)?,
                m.narrow(D::Minus1, d, d)?,
                m.narrow(D::Minus1, 2 * d, d)?,
            );
            let modulated = (normed.broadcast_mul(&(scale + 1.0)?)? + shift)?;
            let mut x = ((gate * modulated)? + &tokens)?;
            for blk in &self.trunk {
                x = blk.forward_with(&x, None)?;
            }
            let delta = self.pose_branch.forward(&self.trunk_norm.forward(&x)?)?;
            let e = match encoding {
                None => delta,
                Some(e) => (e + delta)?,
            };
            let act = activate_pose(&e)?;
            trace.put(format!("camera_head.iter_{k}"), || Ok(act.clone()))?;
            activated = Some(act);
            encoding = Some(e);
        }
        activated.ok_or_else(|| ModelError::Input {
            name: "config".into(),
            reason: "camera_head.num_iterations is 0".into(),
        })
    }
}

/// Translation and quaternion as they are, the field of view through ReLU.
fn activate_pose(e: &Tensor) -> Result<Tensor> {
    let head = e.narrow(D::Minus1, 0, 7)?;
    let fov = e.narrow(D::Minus1, 7, 2)?.relu()?;
    Ok(Tensor::cat(&[head, fov], D::Minus1)?)
}
