//! The DINOv2 ViT with registers (image encoder and 2-channel depth encoder): tokens
//! [cls + pos, registers, patches + pos], pre-norm blocks with LayerScale, final LayerNorm; the
//! output is the normalised patch tokens.

use crate::attention::{attention, merge_heads, split_qkv};
use crate::config::EncoderConfig;
use crate::error::Result;
use crate::layers::{layer_norm, linear, LayerNorm, LayerScale, Linear, Mlp, PatchEmbed, LN_EPS};
use crate::params::Params;
use crate::posembed::resize_grid;
use crate::recompute::{run_block, RecomputedGrads};
use crate::trace::Trace;
use candle_core::{Module, Tensor};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

struct VitBlock {
    norm1: LayerNorm,
    qkv: Linear,
    proj: Linear,
    ls1: LayerScale,
    norm2: LayerNorm,
    mlp: Mlp,
    ls2: LayerScale,
    heads: usize,
}

impl VitBlock {
    fn load(p: &mut Params, c: &EncoderConfig) -> Result<Self> {
        let d = c.embed_dim;
        let norm1 = layer_norm(p, "norm1", d, LN_EPS)?;
        let mut a = p.pp("attn");
        let qkv = linear(&mut a, "qkv", d, 3 * d)?;
        let proj = linear(&mut a, "proj", d, d)?;
        let ls1 = LayerScale::load(p, "ls1", d)?;
        let norm2 = layer_norm(p, "norm2", d, LN_EPS)?;
        let mlp = Mlp::load(p, "mlp", d, c.mlp_hidden, d)?;
        let ls2 = LayerScale::load(p, "ls2", d)?;
        Ok(Self {
            norm1,
            qkv,
            proj,
            ls1,
            norm2,
            mlp,
            ls2,
            heads: c.num_heads,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (q, k, v) = split_qkv(&self.qkv.forward(&self.norm1.forward(x)?)?, self.heads)?;
        let scale = 1.0 / (q.dim(3)? as f64).sqrt();
        let a = self
            .proj
            .forward(&merge_heads(&attention(&q, &k, &v, scale)?)?)?;
        let x = (x + self.ls1.forward(&a)?)?;
        let m = self.mlp.forward(&self.norm2.forward(&x)?)?;
        Ok((&x + self.ls2.forward(&m)?)?)
    }
}

pub struct Vit {
    cfg: EncoderConfig,
    cls_token: Tensor,
    pos_embed: Tensor,
    register_tokens: Tensor,
    patch_embed: PatchEmbed,
    blocks: Vec<Arc<VitBlock>>,
    norm: LayerNorm,
    /// Set for training with gradient checkpointing of the blocks.
    recompute: Option<RecomputedGrads>,
    /// Resized position embeddings per patch grid (h, w); the stored grid is constant.
    pos_cache: Mutex<HashMap<(usize, usize), Tensor>>,
}

impl Vit {
    /// `patch_embed_last`: the depth encoder replaces its patch embedding after construction, so
    /// its `patch_embed.*` keys come after `norm.*` in the state dict.
    pub fn load(p: &mut Params, cfg: &EncoderConfig, patch_embed_last: bool) -> Result<Self> {
        let d = cfg.embed_dim;
        let [gh, gw] = cfg.pos_embed_grid;
        let cls_token = p.get("cls_token", &[1, 1, d])?;
        let pos_embed = p.get("pos_embed", &[1, 1 + gh * gw, d])?;
        let register_tokens = p.get("register_tokens", &[1, cfg.num_registers, d])?;
        if cfg.mask_token {
            // Only masked pre-training uses it; asked for so the checkpoint's keys all match.
            p.get("mask_token", &[1, d])?;
        }
        let mut patch_embed = None;
        if !patch_embed_last {
            patch_embed = Some(PatchEmbed::load(
                p,
                "patch_embed",
                cfg.in_chans,
                d,
                cfg.patch_size,
            )?);
        }
        let mut blocks = Vec::with_capacity(cfg.depth);
        for i in 0..cfg.depth {
            blocks.push(Arc::new(VitBlock::load(&mut p.pp("blocks").pp(i), cfg)?));
        }
        let norm = layer_norm(p, "norm", d, LN_EPS)?;
        let patch_embed = match patch_embed {
            Some(pe) => pe,
            None => PatchEmbed::load(p, "patch_embed", cfg.in_chans, d, cfg.patch_size)?,
        };
        Ok(Self {
            cfg: cfg.clone(),
            cls_token,
            pos_embed,
            register_tokens,
            patch_embed,
            blocks,
            norm,
            pos_cache: Mutex::new(HashMap::new()),
            recompute: None,
        })
    }

    /// Checkpoint every block from now on, their parameter gradients going to `sink`.
    pub fn recompute_blocks(&mut self, sink: RecomputedGrads) {
        self.recompute = Some(sink);
    }

    pub fn patch_size(&self) -> usize {
        self.cfg.patch_size
    }

    /// cls position embedding + the grid resized to (h, w): (1, 1 + h·w, C).
    fn pos_embed_for(&self, h: usize, w: usize) -> Result<Tensor> {
        if self.pos_embed.track_op() {
            return self.pos_embed_differentiable(h, w);
        }
        let mut cache = self.pos_cache.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(t) = cache.get(&(h, w)) {
            return Ok(t.clone());
        }
        let d = self.cfg.embed_dim;
        let [gh, gw] = self.cfg.pos_embed_grid;
        let pe = self.pos_embed.squeeze(0)?;
        let cls = pe.narrow(0, 0, 1)?;
        let grid: Vec<f32> = pe.narrow(0, 1, gh * gw)?.flatten_all()?.to_vec1()?;
        let resized = resize_grid(&grid, gh, gw, d, h, w);
        let patches = Tensor::from_vec(resized, (h * w, d), pe.device())?;
        let t = Tensor::cat(&[cls, patches], 0)?.unsqueeze(0)?;
        cache.insert((h, w), t.clone());
        Ok(t)
    }

    /// [`Self::pos_embed_for`] as matrix products, so that a trainable `pos_embed` receives its
    /// gradient (same weights; f32 products instead of the host's f64 sums).
    fn pos_embed_differentiable(&self, h: usize, w: usize) -> Result<Tensor> {
        let d = self.cfg.embed_dim;
        let [gh, gw] = self.cfg.pos_embed_grid;
        let pe = self.pos_embed.squeeze(0)?;
        let cls = pe.narrow(0, 0, 1)?;
        let grid = pe
            .narrow(0, 1, gh * gw)?
            .reshape((gh, gw, d))?
            .permute((2, 0, 1))?;
        let resized = crate::resample::resize_last_two(
            &grid,
            &crate::posembed::aa_bicubic_weights(gh, h),
            &crate::posembed::aa_bicubic_weights(gw, w),
        )?; // (d, h, w)
        let patches = resized.permute((1, 2, 0))?.reshape((h * w, d))?;
        Ok(Tensor::cat(&[cls, patches], 0)?.unsqueeze(0)?)
    }

    /// `x` (B, in_chans, H, W) → normalised patch tokens (B, h·w, C). Intermediates are recorded
    /// under `name.*`.
    pub fn forward(&self, x: &Tensor, name: &str, trace: &mut Trace) -> Result<Tensor> {
        let (b, _, hh, ww) = x.dims4()?;
        let (h, w) = (hh / self.cfg.patch_size, ww / self.cfg.patch_size);
        let d = self.cfg.embed_dim;
        let patches = self.patch_embed.forward(x)?;
        trace.put(format!("{name}.patch_embed"), || Ok(patches.clone()))?;
        let pos = self.pos_embed_for(h, w)?;
        trace.put(format!("{name}.pos_embed_interp"), || Ok(pos.clone()))?;
        let cls = self.cls_token.broadcast_as((b, 1, d))?;
        let tokens = Tensor::cat(&[cls, patches], 1)?.broadcast_add(&pos)?;
        let regs = self
            .register_tokens
            .broadcast_as((b, self.cfg.num_registers, d))?;
        let mut x = Tensor::cat(
            &[tokens.narrow(1, 0, 1)?, regs, tokens.narrow(1, 1, h * w)?],
            1,
        )?;
        trace.put(format!("{name}.tokens_in"), || Ok(x.clone()))?;
        for (i, blk) in self.blocks.iter().enumerate() {
            let blk = Arc::clone(blk);
            x = run_block(self.recompute.as_ref(), &x, move |x| blk.forward(x))?;
            trace.put(format!("{name}.block_{i}"), || Ok(x.clone()))?;
        }
        let out = self
            .norm
            .forward(&x)?
            .narrow(1, 1 + self.cfg.num_registers, h * w)?
            .contiguous()?;
        trace.put(format!("{name}.x_norm_patchtokens"), || Ok(out.clone()))?;
        Ok(out)
    }
}
