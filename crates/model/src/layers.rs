//! Parameterised building blocks (Linear, LayerNorm, MLP, LayerScale, convolutions) loaded by
//! their PyTorch names.

use crate::error::Result;
use crate::linear_cpu::LinearOp;
use crate::params::Params;
use crate::precision::{Precision, WeightSide};
use candle_core::{Module, Tensor};

pub use candle_nn::{Conv2d, GroupNorm};

use crate::autograd::needs_grad;
pub use crate::conv3x3_cpu::Padding;

/// A linear layer `x·Wᵀ + b` whose product runs in the network's [`Precision`]: on the CPU one
/// fused product ([`crate::linear_cpu`]) between the format's roundings of its input and
/// output (none in f32); elsewhere candle's product in the format.
pub struct Linear {
    /// (out, in), stored in `precision`.
    weight: Tensor,
    bias: Option<Tensor>,
    precision: Precision,
}

impl Linear {
    pub fn new(weight: Tensor, bias: Option<Tensor>, precision: Precision) -> Result<Self> {
        Ok(Self {
            weight: precision.store(weight)?,
            bias,
            precision,
        })
    }
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let precision = self.precision;
        // (Shape-only placeholder weights have zero strides; they take the general path.)
        let trainable =
            needs_grad(&[x, &self.weight]) || self.bias.as_ref().is_some_and(|b| b.track_op());
        if x.device().is_cpu()
            && x.dtype() == candle_core::DType::F32
            && self.weight.is_contiguous()
            && !trainable
        {
            return precision.cpu_product(x, |x| match &self.bias {
                Some(b) => x.apply_op3_no_bwd(&self.weight, b, &LinearOp::Bias),
                None => x.apply_op2_no_bwd(&self.weight, &LinearOp::NoBias),
            });
        }
        let dims = x.dims();
        let k = *dims.last().unwrap_or(&1);
        let rows = x.elem_count() / k.max(1);
        let y = precision.matmul(&x.reshape((rows, k))?, &self.weight.t()?, WeightSide::Right)?;
        let mut out_dims = dims.to_vec();
        if let Some(last) = out_dims.last_mut() {
            *last = self.weight.dim(0)?;
        }
        let y = y.reshape(out_dims)?;
        match &self.bias {
            Some(b) => y.broadcast_add(b),
            None => Ok(y),
        }
    }
}

/// LayerNorm eps of the ViTs, decoder blocks and heads.
pub const LN_EPS: f64 = 1e-6;
/// PyTorch's default LayerNorm eps: the attention q/k norms, and every LayerNorm of VGGT but
/// its DINOv2 encoder's.
pub const TORCH_LN_EPS: f64 = 1e-5;
/// The eps of the attention q/k norms.
pub const QK_NORM_EPS: f64 = TORCH_LN_EPS;
/// GroupNorm eps of the conv heads.
pub const GN_EPS: f64 = 1e-5;

pub fn linear(p: &mut Params, name: &str, in_dim: usize, out_dim: usize) -> Result<Linear> {
    let mut s = p.pp(name);
    let w = s.get("weight", &[out_dim, in_dim])?;
    let b = s.get("bias", &[out_dim])?;
    Linear::new(w, Some(b), s.precision())
}

pub fn layer_norm(p: &mut Params, name: &str, dim: usize, eps: f64) -> Result<LayerNorm> {
    let mut s = p.pp(name);
    let w = s.get("weight", &[dim])?;
    let b = s.get("bias", &[dim])?;
    Ok(LayerNorm::new(w, b, eps))
}

/// LayerNorm over the last axis with weight and bias: candle's kernel for inference, the same
/// arithmetic as tensor operations when a gradient is needed (the kernel has no backward).
pub struct LayerNorm {
    kernel: candle_nn::LayerNorm,
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl LayerNorm {
    pub fn new(weight: Tensor, bias: Tensor, eps: f64) -> Self {
        Self {
            kernel: candle_nn::LayerNorm::new(weight.clone(), bias.clone(), eps),
            weight,
            bias,
            eps,
        }
    }
}

impl Module for LayerNorm {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        if !needs_grad(&[x, &self.weight, &self.bias]) {
            return self.kernel.forward(x);
        }
        let dtype = x.dtype();
        let x = x.to_dtype(candle_core::DType::F32)?;
        let n = x.dim(candle_core::D::Minus1)? as f64;
        let mean = (x.sum_keepdim(candle_core::D::Minus1)? / n)?;
        let centred = x.broadcast_sub(&mean)?;
        let variance = (centred.sqr()?.sum_keepdim(candle_core::D::Minus1)? / n)?;
        let normed = centred.broadcast_div(&(variance + self.eps)?.sqrt()?)?;
        normed
            .to_dtype(dtype)?
            .broadcast_mul(&self.weight)?
            .broadcast_add(&self.bias)
    }
}

pub fn group_norm(p: &mut Params, name: &str, channels: usize, groups: usize) -> Result<GroupNorm> {
    let mut s = p.pp(name);
    let w = s.get("weight", &[channels])?;
    let b = s.get("bias", &[channels])?;
    Ok(GroupNorm::new(w, b, channels, groups, GN_EPS)?)
}

/// A 1×1 convolution with bias as one matrix product per view, (C_out, C_in) × (C_in, h·w),
/// in the network's [`Precision`]: candle's conv2d first copies the input through im2col.
pub struct Conv1x1 {
    /// (C_out, C_in), stored in `precision`
    weight: Tensor,
    /// (1, C_out, 1)
    bias: Tensor,
    precision: Precision,
}

impl Conv1x1 {
    pub fn load(p: &mut Params, name: &str, cin: usize, cout: usize) -> Result<Self> {
        let mut s = p.pp(name);
        let w = s.get("weight", &[cout, cin, 1, 1])?;
        let b = s.get("bias", &[cout])?;
        Ok(Self {
            weight: s.precision().store(w.reshape((cout, cin))?)?,
            bias: b.reshape((1, cout, 1))?,
            precision: s.precision(),
        })
    }

    /// (B, C_in, H, W) → (B, C_out, H, W).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c, h, w) = x.dims4()?;
        let y = self.precision.matmul(
            &self.weight.broadcast_left(b)?,
            &x.reshape((b, c, h * w))?,
            WeightSide::Left,
        )?;
        Ok(y.broadcast_add(&self.bias)?
            .reshape((b, self.weight.dim(0)?, h, w))?)
    }
}

/// A Conv2d with bias, zero padding `pad` and stride `stride` (VGGT's stride-2 3×3 reduction).
pub fn conv2d(
    p: &mut Params,
    name: &str,
    [cin, cout, k]: [usize; 3],
    stride: usize,
    pad: usize,
) -> Result<Conv2d> {
    let mut s = p.pp(name);
    let w = s.get("weight", &[cout, cin, k, k])?;
    let b = s.get("bias", &[cout])?;
    let cfg = candle_nn::Conv2dConfig {
        stride,
        padding: pad,
        ..Default::default()
    };
    Ok(Conv2d::new(w, Some(b), cfg))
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
        Ok(self
            .fc2
            .forward(&crate::gelu::gelu_erf(&self.fc1.forward(x)?)?)?)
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

/// Floats of one im2col block of [`Conv3x3`] (64 MiB in f32): a 30-view chunk at full size is
/// convolved in bands of rows instead of one multi-GB column matrix.
const COLUMN_BUDGET: usize = 16 << 20;

/// A 3×3 convolution (stride 1, padding 1: replicate, PyTorch `padding_mode='replicate'`, or
/// zeros). On the CPU it is [`crate::conv3x3_cpu`]'s three shifted products; elsewhere it is
/// computed as one matrix product per block of rows: the nine shifted copies of the padded
/// input are stacked into (C·9, rows·W) columns in the (c, ky, kx) order of the PyTorch weight.
/// candle's CPU conv2d gathers its im2col tiles element by element, which made the conv heads
/// the slowest part of the small networks.
pub struct Conv3x3 {
    /// (C_out, C_in·9) stored in `precision`: for [`crate::conv3x3_cpu`] (inference on the
    /// CPU) in (ky, kx, c) order, elsewhere in the (c, ky, kx) order of the PyTorch weight.
    weight: Tensor,
    /// The weight is in the CPU kernel's (ky, kx, c) order.
    taps_first: bool,
    precision: Precision,
    /// (C_out, 1); zeros for a convolution without bias.
    bias: Tensor,
    cin: usize,
    cout: usize,
}

impl Conv3x3 {
    /// A convolution with bias.
    pub fn load(p: &mut Params, name: &str, cin: usize, cout: usize) -> Result<Self> {
        Self::load_with(p, name, cin, cout, true)
    }

    /// With or without a `bias` parameter.
    pub fn load_with(
        p: &mut Params,
        name: &str,
        cin: usize,
        cout: usize,
        has_bias: bool,
    ) -> Result<Self> {
        let mut s = p.pp(name);
        let w = s.get("weight", &[cout, cin, 3, 3])?;
        let b = if has_bias {
            s.get("bias", &[cout])?
        } else {
            Tensor::zeros(cout, w.dtype(), w.device())?
        };
        // Trainable weights keep the general layout: the CPU kernel has no backward pass.
        let taps_first = w.device().is_cpu() && !needs_grad(&[&w]);
        let weight = if taps_first {
            crate::conv3x3_cpu::weight_taps_first(&w)?
        } else {
            w.reshape((cout, cin * 9))?
        };
        Ok(Self {
            weight: s.precision().store(weight)?,
            taps_first,
            precision: s.precision(),
            bias: b.reshape((cout, 1))?,
            cin,
            cout,
        })
    }

    /// (B, C_in, H, W) → (B, C_out, H, W), replicate padding of 1 on every side.
    pub fn forward_replicate(&self, x: &Tensor) -> Result<Tensor> {
        self.forward(x, Padding::Replicate)
    }

    /// (B, C_in, H, W) → (B, C_out, H, W), zero padding of 1 on every side.
    pub fn forward_zeros(&self, x: &Tensor) -> Result<Tensor> {
        self.forward(x, Padding::Zeros)
    }

    fn forward(&self, x: &Tensor, padding: Padding) -> Result<Tensor> {
        let (b, c, h, w) = x.dims4()?;
        if c != self.cin {
            Err(candle_core::Error::Msg(format!(
                "conv3x3: {c} input channels, expected {}",
                self.cin
            )))?;
        }
        // The weight's order follows its device (see `load`).
        if self.taps_first {
            if needs_grad(&[x]) {
                Err(candle_core::Error::Msg(
                    "conv3x3: a gradient through the CPU kernel needs trainable weights".into(),
                ))?;
            }
            return Ok(self.precision.cpu_product(x, |x| {
                x.apply_op3_no_bwd(
                    &self.weight,
                    &self.bias,
                    &crate::conv3x3_cpu::Conv3x3Cpu(padding),
                )
            })?);
        }
        let padded = match padding {
            Padding::Replicate => x.pad_with_same(2, 1, 1)?.pad_with_same(3, 1, 1)?,
            Padding::Zeros => x.pad_with_zeros(2, 1, 1)?.pad_with_zeros(3, 1, 1)?,
        };
        let per_row = 9 * c * w;
        if b * h * per_row <= COLUMN_BUDGET {
            return self.rows(&padded, 0, h, w);
        }
        let band = (COLUMN_BUDGET / per_row).max(1);
        let mut views = Vec::with_capacity(b);
        for v in 0..b {
            let one = padded.narrow(0, v, 1)?;
            let mut parts = Vec::with_capacity(h.div_ceil(band));
            let mut r0 = 0;
            while r0 < h {
                let len = band.min(h - r0);
                parts.push(self.rows(&one, r0, len, w)?);
                r0 += len;
            }
            views.push(Tensor::cat(&parts, 2)?);
        }
        Ok(Tensor::cat(&views, 0)?)
    }

    /// Output rows `r0..r0 + len` of the padded input (B, C, H + 2, W + 2).
    fn rows(&self, padded: &Tensor, r0: usize, len: usize, w: usize) -> Result<Tensor> {
        let (b, c, _, _) = padded.dims4()?;
        let mut taps = Vec::with_capacity(9);
        for ky in 0..3 {
            let band = padded.narrow(2, r0 + ky, len)?;
            for kx in 0..3 {
                taps.push(band.narrow(3, kx, w)?.contiguous()?.unsqueeze(2)?);
            }
        }
        let cols = Tensor::cat(&taps, 2)?.reshape((b, c * 9, len * w))?;
        let y = self
            .precision
            .matmul(&self.weight.broadcast_left(b)?, &cols, WeightSide::Left)?;
        Ok(y.broadcast_add(&self.bias)?
            .reshape((b, self.cout, len, w))?)
    }
}

/// A ConvTranspose2d whose stride equals its kernel k (no overlap; k = 2 in the conv heads, 4
/// and 2 in VGGT's DPT heads): one matrix product (C_out·k², C_in) × (C_in, h·w) and an
/// interleave of the k² sub-pixel planes. candle's CPU transposed convolution is a scalar loop.
pub struct ConvTransposeStrided {
    /// (C_out·k², C_in), rows in (o, dy, dx) order, stored in `precision`
    weight: Tensor,
    precision: Precision,
    /// (1, C_out, 1, 1)
    bias: Tensor,
    cout: usize,
    k: usize,
}

impl ConvTransposeStrided {
    pub fn load(p: &mut Params, name: &str, cin: usize, cout: usize, k: usize) -> Result<Self> {
        let mut s = p.pp(name);
        // PyTorch stores ConvTranspose2d weights as (in, out, k, k).
        let w = s.get("weight", &[cin, cout, k, k])?;
        let b = s.get("bias", &[cout])?;
        let weight = w
            .permute((1, 2, 3, 0))?
            .contiguous()?
            .reshape((cout * k * k, cin))?;
        Ok(Self {
            weight: s.precision().store(weight)?,
            precision: s.precision(),
            bias: b.reshape((1, cout, 1, 1))?,
            cout,
            k,
        })
    }

    /// (B, C_in, h, w) → (B, C_out, k·h, k·w).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c, h, w) = x.dims4()?;
        let k = self.k;
        let y = self.precision.matmul(
            &self.weight.broadcast_left(b)?,
            &x.reshape((b, c, h * w))?,
            WeightSide::Left,
        )?; // (B, C_out·k², h·w)
        let y = y
            .reshape((b, self.cout, k, k, h, w))?
            .permute((0, 1, 4, 2, 5, 3))?
            .contiguous()?
            .reshape((b, self.cout, k * h, k * w))?;
        Ok(y.broadcast_add(&self.bias)?)
    }
}

/// A patch embedding (`proj` conv with kernel = stride = patch), flattened row-major to
/// (B, h·w, C): the non-overlapping patches are unfolded into rows of (C_in·p·p) and multiplied
/// by the flattened kernel.
pub struct PatchEmbed {
    proj: Linear,
    in_chans: usize,
    patch: usize,
}

impl PatchEmbed {
    pub fn load(
        p: &mut Params,
        name: &str,
        in_chans: usize,
        dim: usize,
        patch: usize,
    ) -> Result<Self> {
        let mut s = p.pp(name).into_pp("proj");
        let w = s.get("weight", &[dim, in_chans, patch, patch])?;
        let b = s.get("bias", &[dim])?;
        Ok(Self {
            proj: Linear::new(
                w.reshape((dim, in_chans * patch * patch))?,
                Some(b),
                s.precision(),
            )?,
            in_chans,
            patch,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c, hh, ww) = x.dims4()?;
        let p = self.patch;
        if c != self.in_chans || hh % p != 0 || ww % p != 0 {
            Err(candle_core::Error::Msg(format!(
                "patch embedding: input ({b}, {c}, {hh}, {ww}), expected {} channels and sides that are multiples of {p}",
                self.in_chans
            )))?;
        }
        let (h, w) = (hh / p, ww / p);
        let patches = x
            .reshape((b, c, h, p, w, p))?
            .permute((0, 2, 4, 1, 3, 5))?
            .contiguous()?
            .reshape((b, h * w, c * p * p))?;
        Ok(self.proj.forward(&patches)?)
    }
}
