//! Parameterised building blocks (Linear, LayerNorm, MLP, LayerScale, convolutions) loaded by
//! their PyTorch names.

use crate::error::Result;
use crate::params::Params;
use candle_core::{Module, Tensor};

pub use candle_nn::{Conv2d, ConvTranspose2d, GroupNorm, LayerNorm, Linear};

/// LayerNorm eps of the ViTs, decoder blocks and heads.
pub const LN_EPS: f64 = 1e-6;
/// PyTorch's default LayerNorm eps, used by the attention q/k norms.
pub const QK_NORM_EPS: f64 = 1e-5;
/// GroupNorm eps of the conv heads.
pub const GN_EPS: f64 = 1e-5;

pub fn linear(p: &mut Params, name: &str, in_dim: usize, out_dim: usize) -> Result<Linear> {
    let mut s = p.pp(name);
    let w = s.get("weight", &[out_dim, in_dim])?;
    let b = s.get("bias", &[out_dim])?;
    Ok(Linear::new(w, Some(b)))
}

pub fn layer_norm(p: &mut Params, name: &str, dim: usize, eps: f64) -> Result<LayerNorm> {
    let mut s = p.pp(name);
    let w = s.get("weight", &[dim])?;
    let b = s.get("bias", &[dim])?;
    Ok(LayerNorm::new(w, b, eps))
}

pub fn group_norm(p: &mut Params, name: &str, channels: usize, groups: usize) -> Result<GroupNorm> {
    let mut s = p.pp(name);
    let w = s.get("weight", &[channels])?;
    let b = s.get("bias", &[channels])?;
    Ok(GroupNorm::new(w, b, channels, groups, GN_EPS)?)
}

/// A Conv2d with bias; `padding` is zero padding (replicate padding is applied by the caller).
pub fn conv2d(
    p: &mut Params,
    name: &str,
    cin: usize,
    cout: usize,
    k: usize,
    stride: usize,
) -> Result<Conv2d> {
    let mut s = p.pp(name);
    let w = s.get("weight", &[cout, cin, k, k])?;
    let b = s.get("bias", &[cout])?;
    let cfg = candle_nn::Conv2dConfig {
        stride,
        ..Default::default()
    };
    Ok(Conv2d::new(w, Some(b), cfg))
}

pub fn conv_transpose2x2(
    p: &mut Params,
    name: &str,
    cin: usize,
    cout: usize,
) -> Result<ConvTranspose2d> {
    let mut s = p.pp(name);
    // PyTorch stores ConvTranspose2d weights as (in, out, k, k).
    let w = s.get("weight", &[cin, cout, 2, 2])?;
    let b = s.get("bias", &[cout])?;
    let cfg = candle_nn::ConvTranspose2dConfig {
        stride: 2,
        ..Default::default()
    };
    Ok(ConvTranspose2d::new(w, Some(b), cfg))
}

/// `fc1 → GELU (erf) → fc2`.
pub struct Mlp {
    fc1: Linear,
    fc2: Linear,
}

impl Mlp {
    pub fn load(p: &mut Params, name: &str, dim: usize, hidden: usize, out: usize) -> Result<Self> {
        let mut s = p.pp(name);
        let fc1 = linear(&mut s, "fc1", dim, hidden)?;
        let fc2 = linear(&mut s, "fc2", hidden, out)?;
        Ok(Self { fc1, fc2 })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(self.fc2.forward(&self.fc1.forward(x)?.gelu_erf()?)?)
    }
}

/// Per-channel scaling of a residual branch.
pub struct LayerScale {
    gamma: Tensor,
}

impl LayerScale {
    pub fn load(p: &mut Params, name: &str, dim: usize) -> Result<Self> {
        Ok(Self {
            gamma: p.pp(name).get("gamma", &[dim])?,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(x.broadcast_mul(&self.gamma)?)
    }
}

/// A 14×14 patch embedding (`proj` conv with kernel = stride = patch), flattened row-major to
/// (B, h·w, C).
pub struct PatchEmbed {
    proj: Conv2d,
}

impl PatchEmbed {
    pub fn load(
        p: &mut Params,
        name: &str,
        in_chans: usize,
        dim: usize,
        patch: usize,
    ) -> Result<Self> {
        let mut s = p.pp(name);
        Ok(Self {
            proj: conv2d(&mut s, "proj", in_chans, dim, patch, patch)?,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = self.proj.forward(x)?; // (B, C, h, w)
        Ok(y.flatten_from(2)?.transpose(1, 2)?.contiguous()?)
    }
}

/// A 3×3 convolution with replicate padding (PyTorch `padding_mode='replicate'`).
pub fn conv3x3_replicate(conv: &Conv2d, x: &Tensor) -> Result<Tensor> {
    let padded = x.pad_with_same(2, 1, 1)?.pad_with_same(3, 1, 1)?;
    Ok(conv.forward(&padded)?)
}
