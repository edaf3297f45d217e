//! Pi3X pose injection: a parallel attention + MLP block whose attention is PRoPE (projective
//! positional encoding, "GTA" form without intrinsics). Each head is split [D/2 | D/4 | D/4]:
//! the first part is a stack of 4-vectors transformed by the camera's world-to-camera matrix V
//! (Vᵀ for queries, V⁻¹ for keys and values, V for the output), the others get 1-D rotary
//! embeddings of the patch column and row (0-based, opposite sign to RoPE2D, inverted on the
//! output).

use crate::attention::{attention, merge_heads, split_qkv};
use crate::config::PoseInjectConfig;
use crate::error::Result;
use crate::layers::{layer_norm, linear, LayerNorm, LayerScale, Linear, Mlp, LN_EPS, QK_NORM_EPS};
use crate::params::Params;
use crate::rope::AxisTable;
use candle_core::{Device, Module, Tensor, D};
use nalgebra::Matrix4;

pub struct PoseInjectBlock {
    norm1: LayerNorm,
    qkv: Linear,
    proj: Linear,
    q_norm: LayerNorm,
    k_norm: LayerNorm,
    ls1: LayerScale,
    norm2: LayerNorm,
    mlp: Mlp,
    ls2: LayerScale,
    heads: usize,
    base: f64,
}

/// The per-token transforms of one PRoPE call.
struct Prope {
    /// Right-multipliers (row-vector form) of the 4-vector part, (P, 4, 4) each.
    q_mat: Tensor,
    kv_mat: Tensor,
    o_mat: Tensor,
    x: AxisTable,
    y: AxisTable,
    cameras: usize,
    head_dim: usize,
}

fn mats_tensor(mats: &[Matrix4<f64>], device: &Device) -> Result<Tensor> {
    let mut data = Vec::with_capacity(mats.len() * 16);
    for m in mats {
        for r in 0..4 {
            for c in 0..4 {
                data.push(m[(r, c)] as f32);
            }
        }
    }
    Ok(Tensor::from_vec(data, (mats.len(), 4, 4), device)?)
}

impl Prope {
    fn new(
        viewmats: &[Matrix4<f64>],
        h: usize,
        w: usize,
        head_dim: usize,
        base: f64,
        device: &Device,
    ) -> Result<Self> {
        // Column vectors transform as M·x; with tokens as row vectors that is x·Mᵀ.
        let q: Vec<_> = viewmats.to_vec(); // (Vᵀ)ᵀ
        let kv: Vec<_> = viewmats
            .iter()
            .map(|v| {
                v.try_inverse()
                    .unwrap_or_else(Matrix4::identity)
                    .transpose()
            })
            .collect();
        let o: Vec<_> = viewmats.iter().map(|v| v.transpose()).collect();
        let nf = head_dim / 8;
        let freqs: Vec<f32> = (0..nf)
            .map(|i| base.powf(-(i as f64) / nf as f64) as f32)
            .collect();
        let mut xs = Vec::with_capacity(viewmats.len() * h * w);
        let mut ys = Vec::with_capacity(viewmats.len() * h * w);
        for _ in viewmats {
            for r in 0..h {
                for c in 0..w {
                    xs.push(c as f32);
                    ys.push(r as f32);
                }
            }
        }
        Ok(Self {
            q_mat: mats_tensor(&q, device)?,
            kv_mat: mats_tensor(&kv, device)?,
            o_mat: mats_tensor(&o, device)?,
            x: AxisTable::new(&xs, &freqs, device)?,
            y: AxisTable::new(&ys, &freqs, device)?,
            cameras: viewmats.len(),
            head_dim,
        })
    }

    /// `t` (1, H, T, D); `forward` selects the q/kv rotation sign, `mat` the 4×4 part.
    fn apply(&self, t: &Tensor, mat: &Tensor, forward: bool) -> Result<Tensor> {
        let (_, heads, tokens, d) = t.dims4()?;
        let (dp, dr) = (d / 2, d / 4);
        let pose = t.narrow(D::Minus1, 0, dp)?.contiguous()?;
        let pose = pose
            .reshape((heads, self.cameras, tokens / self.cameras * dp / 4, 4))?
            .broadcast_matmul(&mat.unsqueeze(0)?)?
            .reshape((1, heads, tokens, dp))?;
        // PRoPE rotates as [a·cos + b·sin, −a·sin + b·cos]: the split-half rope with sin negated.
        let (rx, ry) = if forward {
            (self.x.inverse()?, self.y.inverse()?)
        } else {
            (self.x.clone_table(), self.y.clone_table())
        };
        let px = rx.rotate(&t.narrow(D::Minus1, dp, dr)?)?;
        let py = ry.rotate(&t.narrow(D::Minus1, dp + dr, dr)?)?;
        debug_assert_eq!(d, self.head_dim);
        Ok(Tensor::cat(&[pose, px, py], D::Minus1)?)
    }
}

impl PoseInjectBlock {
    pub fn load(p: &mut Params, cfg: &PoseInjectConfig) -> Result<Self> {
        let d = cfg.dim;
        let hd = d / cfg.num_heads;
        let norm1 = layer_norm(p, "norm1", d, LN_EPS)?;
        let mut a = p.pp("attn");
        let qkv = linear(&mut a, "qkv", d, 3 * d)?;
        let proj = linear(&mut a, "proj", d, d)?;
        let q_norm = layer_norm(&mut a, "q_norm", hd, QK_NORM_EPS)?;
        let k_norm = layer_norm(&mut a, "k_norm", hd, QK_NORM_EPS)?;
        let ls1 = LayerScale::load(p, "ls1", d)?;
        let norm2 = layer_norm(p, "norm2", d, LN_EPS)?;
        let mlp = Mlp::load(p, "mlp", d, cfg.mlp_hidden, d)?;
        let ls2 = LayerScale::load(p, "ls2", d)?;
        Ok(Self {
            norm1,
            qkv,
            proj,
            q_norm,
            k_norm,
            ls1,
            norm2,
            mlp,
            ls2,
            heads: cfg.num_heads,
            base: cfg.prope_freq_base,
        })
    }

    /// `x` (1, P·h·w, C): the patch tokens of the P posed views of one batch element, view by
    /// view; `viewmats` their world-to-camera matrices. Returns `ls1(attn) + ls2(mlp)` (the
    /// caller adds it to the hidden state).
    pub fn forward(
        &self,
        x: &Tensor,
        viewmats: &[Matrix4<f64>],
        h: usize,
        w: usize,
    ) -> Result<Tensor> {
        let (q, k, v) = split_qkv(&self.qkv.forward(&self.norm1.forward(x)?)?, self.heads)?;
        let q = self.q_norm.forward(&q)?;
        let k = self.k_norm.forward(&k)?;
        let hd = q.dim(3)?;
        let prope = Prope::new(viewmats, h, w, hd, self.base, x.device())?;
        let q = prope.apply(&q, &prope.q_mat, true)?;
        let k = prope.apply(&k, &prope.kv_mat, true)?;
        let v = prope.apply(&v, &prope.kv_mat, true)?;
        let o = attention(&q, &k, &v, 1.0 / (hd as f64).sqrt())?;
        let o = prope.apply(&o, &prope.o_mat, false)?;
        let a = self.ls1.forward(&self.proj.forward(&merge_heads(&o)?)?)?;
        let m = self
            .ls2
            .forward(&self.mlp.forward(&self.norm2.forward(x)?)?)?;
        Ok((a + m)?)
    }
}
