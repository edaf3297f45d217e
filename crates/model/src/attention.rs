//! Scaled dot-product attention that never materialises a full score matrix. Global decoder
//! attention over a 30-view chunk (31,000 tokens) would otherwise need 62 GB. On the CPU it is
//! the fused tiled kernel of [`crate::fused_attention`]; on other devices queries are processed
//! in chunks sized so each chunk's scores stay within a fixed budget.

use crate::error::Result;
use crate::fused_attention::FusedAttention;
use candle_core::{DType, Device, Tensor, D};

/// Upper bound on the floats of one chunk of attention scores (32 MiB in f32) where memory is
/// the host's.
const SCORE_BUDGET: usize = 8 << 20;

/// The same bound on a GPU (1 GiB in f32): a GPU has the memory, and with the host's budget a
/// 30-view chunk's global attention would be thousands of kernel launches of 16 query rows.
const GPU_SCORE_BUDGET: usize = 1 << 28;

/// softmax(q·kᵀ·scale)·v for q (B, H, Lq, D), k and v (B, H, Lk, D); returns (B, H, Lq, D).
/// With a gradient to keep, the chunked matmul + softmax path (the fused kernel has no
/// backward pass).
pub fn attention(q: &Tensor, k: &Tensor, v: &Tensor, scale: f64) -> Result<Tensor> {
    if matches!(q.device(), Device::Cpu) && !crate::autograd::needs_grad(&[q, k, v]) {
        return fused_cpu(q, k, v, scale);
    }
    chunked(q, k, v, scale)
}

/// The fused kernel, in f32 whatever the storage dtype (as autocast runs attention's softmax).
fn fused_cpu(q: &Tensor, k: &Tensor, v: &Tensor, scale: f64) -> Result<Tensor> {
    let dtype = q.dtype();
    let prepare = |t: &Tensor| -> Result<Tensor> {
        let t = t.to_dtype(DType::F32)?;
        Ok(if t.stride().last() == Some(&1) {
            t
        } else {
            t.contiguous()?
        })
    };
    let op = FusedAttention {
        scale: scale as f32,
    };
    let out = prepare(q)?.apply_op3_no_bwd(&prepare(k)?, &prepare(v)?, &op)?;
    Ok(out.to_dtype(dtype)?)
}

/// Matmul + softmax over query chunks whose scores stay within the device's budget.
pub fn chunked(q: &Tensor, k: &Tensor, v: &Tensor, scale: f64) -> Result<Tensor> {
    let (b, h, lq, _) = q.dims4()?;
    let lk = k.dim(2)?;
    let kt = k.t()?.contiguous()?;
    let v = v.contiguous()?;
    let budget = if q.device().is_cpu() {
        SCORE_BUDGET
    } else {
        GPU_SCORE_BUDGET
    };
    let rows = (budget / (b * h * lk).max(1)).max(1);
    let one = |q: &Tensor| -> Result<Tensor> {
        let scores = (q.contiguous()?.matmul(&kt)? * scale)?;
        // The softmax kernel has no backward pass; the composed softmax is the same function.
        let probs = if scores.track_op() {
            candle_nn::ops::softmax(&scores, D::Minus1)?
        } else {
            candle_nn::ops::softmax_last_dim(&scores)?
        };
        Ok(probs.matmul(&v)?)
    };
    if lq <= rows {
        return one(q);
    }
    let mut parts = Vec::with_capacity(lq.div_ceil(rows));
    let mut start = 0;
    while start < lq {
        let len = rows.min(lq - start);
        parts.push(one(&q.narrow(2, start, len)?)?);
        start += len;
    }
    Ok(Tensor::cat(&parts, D::Minus2)?)
}

/// Split (B, L, 3·C) qkv into q, k, v of shape (B, H, L, C/H).
pub fn split_qkv(qkv: &Tensor, heads: usize) -> Result<(Tensor, Tensor, Tensor)> {
    let (b, l, c3) = qkv.dims3()?;
    let hd = c3 / 3 / heads;
    let qkv = qkv
        .reshape((b, l, 3, heads, hd))?
        .permute((2, 0, 3, 1, 4))?;
    Ok((
        qkv.get(0)?.contiguous()?,
        qkv.get(1)?.contiguous()?,
        qkv.get(2)?.contiguous()?,
    ))
}

/// (B, H, L, Dh) → (B, L, H·Dh).
pub fn merge_heads(x: &Tensor) -> Result<Tensor> {
    let (b, h, l, d) = x.dims4()?;
    Ok(x.transpose(1, 2)?.contiguous()?.reshape((b, l, h * d))?)
}
