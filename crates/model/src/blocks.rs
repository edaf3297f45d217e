//! Transformer blocks with 2-D RoPE: the decoder's `BlockRope` (q/k LayerNorm and LayerScale),
//! the head decoders (`TransformerDecoder`, frame attention only) and the metric branch's
//! cross-attention-only decoder.

use crate::attention::{attention, merge_heads, split_qkv};
use crate::config::{HeadDecoderConfig, MetricDecoderConfig};
use crate::error::Result;
use crate::layers::{layer_norm, linear, LayerNorm, LayerScale, Linear, Mlp, LN_EPS, QK_NORM_EPS};
use crate::params::Params;
use crate::recompute::{run_block, RecomputedGrads};
use crate::rope::Rope2d;
use candle_core::{Module, Tensor};
use std::sync::Arc;

/// Pre-norm block: `x += ls1(attn(norm1(x)))`, `x += ls2(mlp(norm2(x)))`, 2-D RoPE on q and k.
pub struct RopeBlock {
    norm1: LayerNorm,
    qkv: Linear,
    q_norm: Option<LayerNorm>,
    k_norm: Option<LayerNorm>,
    proj: Linear,
    ls1: Option<LayerScale>,
    norm2: LayerNorm,
    mlp: Mlp,
    ls2: Option<LayerScale>,
    heads: usize,
}

/// What distinguishes the reference's pre-norm blocks from one another.
#[derive(Clone, Copy, Debug)]
pub struct BlockOptions {
    /// LayerNorms of q and k per head (eps [`QK_NORM_EPS`]).
    pub qk_norm: bool,
    /// LayerScale after the attention and the MLP.
    pub layer_scale: bool,
    /// eps of `norm1` and `norm2`.
    pub norm_eps: f64,
    /// The reference's attention registers its q/k norms before `proj` (VGGT) rather than
    /// after it (Pi3): only the order in which the parameters are asked for, which the
    /// state-dict manifests keep.
    pub qk_norm_before_proj: bool,
}

impl BlockOptions {
    /// Pi3's decoder blocks: q/k norms and LayerScale.
    pub const PI3_DECODER: Self = Self {
        qk_norm: true,
        layer_scale: true,
        norm_eps: LN_EPS,
        qk_norm_before_proj: false,
    };
    /// Pi3's head decoders: neither.
    pub const PI3_HEAD: Self = Self {
        qk_norm: false,
        layer_scale: false,
        norm_eps: LN_EPS,
        qk_norm_before_proj: false,
    };
}

impl RopeBlock {
    pub fn load(
        p: &mut Params,
        dim: usize,
        heads: usize,
        mlp_hidden: usize,
        options: BlockOptions,
    ) -> Result<Self> {
        let hd = dim / heads;
        let norm1 = layer_norm(p, "norm1", dim, options.norm_eps)?;
        let mut a = p.pp("attn");
        let qkv = linear(&mut a, "qkv", dim, 3 * dim)?;
        let qk_norms = |a: &mut Params| -> Result<(Option<LayerNorm>, Option<LayerNorm>)> {
            Ok(if options.qk_norm {
                (
                    Some(layer_norm(a, "q_norm", hd, QK_NORM_EPS)?),
                    Some(layer_norm(a, "k_norm", hd, QK_NORM_EPS)?),
                )
            } else {
                (None, None)
            })
        };
        let (q_norm, k_norm, proj);
        if options.qk_norm_before_proj {
            (q_norm, k_norm) = qk_norms(&mut a)?;
            proj = linear(&mut a, "proj", dim, dim)?;
        } else {
            proj = linear(&mut a, "proj", dim, dim)?;
            (q_norm, k_norm) = qk_norms(&mut a)?;
        }
        let ls1 = if options.layer_scale {
            Some(LayerScale::load(p, "ls1", dim)?)
        } else {
            None
        };
        let norm2 = layer_norm(p, "norm2", dim, options.norm_eps)?;
        let mlp = Mlp::load(p, "mlp", dim, mlp_hidden, dim)?;
        let ls2 = if options.layer_scale {
            Some(LayerScale::load(p, "ls2", dim)?)
        } else {
            None
        };
        Ok(Self {
            norm1,
            qkv,
            q_norm,
            k_norm,
            proj,
            ls1,
            norm2,
            mlp,
            ls2,
            heads,
        })
    }

    /// `x` (B, T, C) with RoPE tables for its T positions.
    pub fn forward(&self, x: &Tensor, rope: &Rope2d) -> Result<Tensor> {
        self.forward_with(x, Some(rope))
    }

    /// `x` (B, T, C), with RoPE on q and k when `rope` is given (tables for the T positions).
    pub fn forward_with(&self, x: &Tensor, rope: Option<&Rope2d>) -> Result<Tensor> {
        let (mut q, mut k, v) = split_qkv(&self.qkv.forward(&self.norm1.forward(x)?)?, self.heads)?;
        if let (Some(qn), Some(kn)) = (&self.q_norm, &self.k_norm) {
            q = qn.forward(&q)?;
            k = kn.forward(&k)?;
        }
        if let Some(rope) = rope {
            q = rope.apply(&q)?;
            k = rope.apply(&k)?;
        }
        let scale = 1.0 / (q.dim(3)? as f64).sqrt();
        let mut a = self
            .proj
            .forward(&merge_heads(&attention(&q, &k, &v, scale)?)?)?;
        if let Some(ls) = &self.ls1 {
            a = ls.forward(&a)?;
        }
        let x = (x + a)?;
        let mut m = self.mlp.forward(&self.norm2.forward(&x)?)?;
        if let Some(ls) = &self.ls2 {
            m = ls.forward(&m)?;
        }
        Ok((&x + m)?)
    }
}

/// `projects` → frame-attention blocks → `linear_out`.
pub struct HeadDecoder {
    projects: Linear,
    blocks: Vec<Arc<RopeBlock>>,
    linear_out: Linear,
    pub cfg: HeadDecoderConfig,
    /// Set for training with gradient checkpointing of the blocks.
    recompute: Option<RecomputedGrads>,
}

impl HeadDecoder {
    pub fn load(p: &mut Params, cfg: &HeadDecoderConfig) -> Result<Self> {
        let projects = linear(p, "projects", cfg.in_dim, cfg.dim)?;
        let mut blocks = Vec::with_capacity(cfg.depth);
        for i in 0..cfg.depth {
            blocks.push(Arc::new(RopeBlock::load(
                &mut p.pp("blocks").pp(i),
                cfg.dim,
                cfg.num_heads,
                cfg.mlp_hidden,
                BlockOptions::PI3_HEAD,
            )?));
        }
        let linear_out = linear(p, "linear_out", cfg.dim, cfg.out_dim)?;
        Ok(Self {
            projects,
            blocks,
            linear_out,
            cfg: cfg.clone(),
            recompute: None,
        })
    }

    /// Checkpoint every block from now on, their parameter gradients going to `sink`.
    pub fn recompute_blocks(&mut self, sink: RecomputedGrads) {
        self.recompute = Some(sink);
    }

    /// `x` (B·N, T, in_dim), per-view positions → (B·N, T, out_dim).
    pub fn forward(&self, x: &Tensor, rope: &Rope2d) -> Result<Tensor> {
        let mut h = self.projects.forward(x)?;
        for blk in &self.blocks {
            let (blk, rope) = (Arc::clone(blk), rope.clone());
            h = run_block(self.recompute.as_ref(), &h, move |x| blk.forward(x, &rope))?;
        }
        Ok(self.linear_out.forward(&h)?)
    }
}

/// `x += cross_attn(norm2(x), norm_y(ctx))`, `x += mlp(norm3(x))`.
struct CrossOnlyBlock {
    norm2: LayerNorm,
    norm_y: LayerNorm,
    q_proj: Linear,
    k_proj: Linear,
    v_proj: Linear,
    proj: Linear,
    norm3: LayerNorm,
    mlp: Mlp,
    heads: usize,
}

impl CrossOnlyBlock {
    fn load(p: &mut Params, c: &MetricDecoderConfig) -> Result<Self> {
        let d = c.dim;
        let norm2 = layer_norm(p, "norm2", d, LN_EPS)?;
        let norm_y = layer_norm(p, "norm_y", d, LN_EPS)?;
        let mut a = p.pp("cross_attn");
        let q_proj = linear(&mut a, "q_proj", d, d)?;
        let k_proj = linear(&mut a, "k_proj", d, d)?;
        let v_proj = linear(&mut a, "v_proj", d, d)?;
        let proj = linear(&mut a, "proj", d, d)?;
        let norm3 = layer_norm(p, "norm3", d, LN_EPS)?;
        let mlp = Mlp::load(p, "mlp", d, c.mlp_hidden, d)?;
        Ok(Self {
            norm2,
            norm_y,
            q_proj,
            k_proj,
            v_proj,
            proj,
            norm3,
            mlp,
            heads: c.num_heads,
        })
    }

    fn heads_of(&self, t: &Tensor) -> Result<Tensor> {
        let (b, l, c) = t.dims3()?;
        Ok(t.reshape((b, l, self.heads, c / self.heads))?
            .transpose(1, 2)?
            .contiguous()?)
    }

    fn forward(
        &self,
        x: &Tensor,
        ctx: &Tensor,
        q_rope: &Rope2d,
        k_rope: &Rope2d,
    ) -> Result<Tensor> {
        let y = self.norm_y.forward(ctx)?;
        let q = q_rope.apply(&self.heads_of(&self.q_proj.forward(&self.norm2.forward(x)?)?)?)?;
        let k = k_rope.apply(&self.heads_of(&self.k_proj.forward(&y)?)?)?;
        let v = self.heads_of(&self.v_proj.forward(&y)?)?;
        let scale = 1.0 / (q.dim(3)? as f64).sqrt();
        let a = self
            .proj
            .forward(&merge_heads(&attention(&q, &k, &v, scale)?)?)?;
        let x = (x + a)?;
        Ok((&x + self.mlp.forward(&self.norm3.forward(&x)?)?)?)
    }
}

/// Pi3X `ContextOnlyTransformerDecoder`: a learned query attends to all tokens of the chunk.
pub struct MetricDecoder {
    projects_x: Linear,
    projects_y: Linear,
    blocks: Vec<CrossOnlyBlock>,
    linear_out: Linear,
    pub cfg: MetricDecoderConfig,
}

impl MetricDecoder {
    pub fn load(p: &mut Params, cfg: &MetricDecoderConfig) -> Result<Self> {
        let projects_x = linear(p, "projects_x", cfg.in_dim, cfg.dim)?;
        let projects_y = linear(p, "projects_y", cfg.in_dim, cfg.dim)?;
        let mut blocks = Vec::with_capacity(cfg.depth);
        for i in 0..cfg.depth {
            blocks.push(CrossOnlyBlock::load(&mut p.pp("blocks").pp(i), cfg)?);
        }
        let linear_out = linear(p, "linear_out", cfg.dim, cfg.out_dim)?;
        Ok(Self {
            projects_x,
            projects_y,
            blocks,
            linear_out,
            cfg: cfg.clone(),
        })
    }

    /// `query` (B, 1, in_dim), `ctx` (B, L, in_dim) → (B, 1, out_dim).
    pub fn forward(
        &self,
        query: &Tensor,
        ctx: &Tensor,
        q_rope: &Rope2d,
        k_rope: &Rope2d,
    ) -> Result<Tensor> {
        let mut x = self.projects_x.forward(query)?;
        let ctx = self.projects_y.forward(ctx)?;
        for blk in &self.blocks {
            x = blk.forward(&x, &ctx, q_rope, k_rope)?;
        }
        Ok(self.linear_out.forward(&x)?)
    }
}
