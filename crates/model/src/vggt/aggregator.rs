//! VGGT's aggregator: DINOv2 patch tokens of every frame, a camera token and register tokens
//! per frame (one learned set for the first frame, another for the rest), then `depth` pairs
//! of a frame-attention block (each frame alone) and a global-attention block (all tokens of
//! the chunk), both with 2-D RoPE. A block pair's output is its two token states side by side.

use crate::blocks::{BlockOptions, RopeBlock};
use crate::error::Result;
use crate::layers::TORCH_LN_EPS;
use crate::params::Params;
use crate::rope::{Positions, Rope2d};
use crate::trace::Trace;
use crate::vggt::config::{AggregatorConfig, VggtConfig};
use crate::vit::Vit;
use candle_core::{DType, Device, Tensor, D};
use std::collections::BTreeMap;

/// The aggregator's blocks: q/k norms, LayerScale and PyTorch's default LayerNorm eps.
pub(crate) const VGGT_BLOCK: BlockOptions = BlockOptions {
    qk_norm: true,
    layer_scale: true,
    norm_eps: TORCH_LN_EPS,
    qk_norm_before_proj: true,
};

/// The ImageNet statistics the aggregator normalises with (its non-persistent buffers).
const RESNET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const RESNET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// The outputs the heads read: block pairs' outputs (B, S, P, 2C) by block index.
pub struct Aggregated {
    pub layers: BTreeMap<usize, Tensor>,
    /// Tokens before the first patch token of a frame (camera + registers).
    pub patch_start: usize,
}

pub struct Aggregator {
    cfg: AggregatorConfig,
    /// (1, 2, 1, C): the first frame's and the other frames' camera token.
    camera_token: Tensor,
    /// (1, 2, R, C)
    register_token: Tensor,
    encoder: Vit,
    frame_blocks: Vec<RopeBlock>,
    global_blocks: Vec<RopeBlock>,
    mean: Tensor,
    std: Tensor,
}

impl Aggregator {
    /// In the reference's `state_dict()` order: the module's own tokens, then the encoder
    /// (`patch_embed`), the frame blocks and the global blocks.
    pub fn load(p: &mut Params, cfg: &VggtConfig, device: &Device) -> Result<Self> {
        let a = &cfg.aggregator;
        let camera_token = p.get("camera_token", &[1, 2, 1, a.dim])?;
        let register_token = p.get("register_token", &[1, 2, a.num_register_tokens, a.dim])?;
        let encoder = Vit::load(&mut p.pp("patch_embed"), &cfg.encoder, false)?;
        let mut blocks = |name: &str| -> Result<Vec<RopeBlock>> {
            (0..a.depth)
                .map(|i| {
                    RopeBlock::load(
                        &mut p.pp(name).pp(i),
                        a.dim,
                        a.num_heads,
                        a.mlp_hidden,
                        VGGT_BLOCK,
                    )
                })
                .collect()
        };
        let frame_blocks = blocks("frame_blocks")?;
        let global_blocks = blocks("global_blocks")?;
        let stat = |v: [f32; 3]| Tensor::from_vec(v.to_vec(), (1, 3, 1, 1), device);
        Ok(Self {
            cfg: a.clone(),
            camera_token,
            register_token,
            encoder,
            frame_blocks,
            global_blocks,
            mean: stat(RESNET_MEAN)?,
            std: stat(RESNET_STD)?,
        })
    }

    /// `tokens` (1, 2, X, C) → (B·S, X, C): entry 0 for each batch's first frame, entry 1 for
    /// the others.
    fn per_frame(tokens: &Tensor, b: usize, s: usize) -> Result<Tensor> {
        let (_, _, x, c) = tokens.dims4()?;
        let first = tokens.narrow(1, 0, 1)?.broadcast_as((b, 1, x, c))?;
        let all = if s > 1 {
            let rest = tokens.narrow(1, 1, 1)?.broadcast_as((b, s - 1, x, c))?;
            Tensor::cat(&[first, rest], 1)?
        } else {
            first.contiguous()?
        };
        Ok(all.reshape((b * s, x, c))?)
    }

    /// `images` (B, S, 3, H, W) in [0, 1] → the outputs of the block pairs in `keep`.
    pub fn forward(
        &self,
        images: &Tensor,
        keep: &[usize],
        trace: &mut Trace,
    ) -> Result<Aggregated> {
        let (b, s, _, hh, ww) = images.dims5()?;
        let patch = self.encoder_patch();
        let (h, w) = (hh / patch, ww / patch);
        let c = self.cfg.dim;
        let x = images
            .to_dtype(DType::F32)?
            .reshape((b * s, 3, hh, ww))?
            .broadcast_sub(&self.mean)?
            .broadcast_div(&self.std)?;
        let patches = self.encoder.forward(&x, "encoder", trace)?; // (B·S, h·w, C)
        let specials = 1 + self.cfg.num_register_tokens;
        let p = specials + h * w;
        let mut tokens = Tensor::cat(
            &[
                Self::per_frame(&self.camera_token, b, s)?,
                Self::per_frame(&self.register_token, b, s)?,
                patches,
            ],
            1,
        )?;
        trace.put("aggregator.tokens_in", || Ok(tokens.clone()))?;
        // Camera and register tokens at (0, 0), patches at (row + 1, col + 1).
        let pos = Positions::view(specials, h, w);
        let head_dim = c / self.cfg.num_heads;
        let device = images.device();
        let rope_frame = Rope2d::new(self.cfg.rope_freq, head_dim, &pos, device)?;
        let rope_global = Rope2d::new(self.cfg.rope_freq, head_dim, &pos.repeat(s), device)?;
        let mut layers = BTreeMap::new();
        for (i, (frame, global)) in self
            .frame_blocks
            .iter()
            .zip(&self.global_blocks)
            .enumerate()
        {
            let framed = frame
                .forward(&tokens.reshape((b * s, p, c))?, &rope_frame)?
                .reshape((b, s, p, c))?;
            trace.put(format!("aggregator.frame_block_{i}"), || Ok(framed.clone()))?;
            let globaled = global
                .forward(&framed.reshape((b, s * p, c))?, &rope_global)?
                .reshape((b, s, p, c))?;
            trace.put(format!("aggregator.global_block_{i}"), || {
                Ok(globaled.clone())
            })?;
            if keep.contains(&i) {
                layers.insert(i, Tensor::cat(&[&framed, &globaled], D::Minus1)?);
            }
            tokens = globaled;
        }
        Ok(Aggregated {
            layers,
            patch_start: specials,
        })
    }

    pub fn encoder_patch(&self) -> usize {
        self.encoder.patch_size()
    }
}
