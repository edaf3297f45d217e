//! Output heads: Pi3's linear point/confidence heads with pixel shuffle, the MoGe-style conv
//! head of Pi3X/GeoFF3D, and the camera head (residual MLPs, mean pool, translation + 9 values
//! projected onto SO(3)).

use crate::config::{CameraHeadConfig, ConvHeadConfig};
use crate::error::Result;
use crate::layers::{
    group_norm, linear, Conv1x1, Conv3x3, ConvTransposeStrided, GroupNorm, Linear,
};
use crate::params::Params;
use crate::recompute::{run_block, RecomputedGrads};
use crate::trace::Trace;
use candle_core::{Device, Module, Tensor};
use std::sync::Arc;

/// `proj` Linear(C → out·p²) per patch, then pixel shuffle to (B, H, W, out).
pub struct LinearPts3d {
    proj: Linear,
    patch: usize,
}

impl LinearPts3d {
    pub fn load(p: &mut Params, name: &str, dim: usize, out: usize, patch: usize) -> Result<Self> {
        Ok(Self {
            proj: linear(&mut p.pp(name), "proj", dim, out * patch * patch)?,
            patch,
        })
    }

    /// `tokens` (B, h·w, C) → (B, H, W, out).
    pub fn forward(&self, tokens: &Tensor, h: usize, w: usize) -> Result<Tensor> {
        let b = tokens.dim(0)?;
        let y = self
            .proj
            .forward(tokens)?
            .transpose(1, 2)?
            .reshape((b, (), h, w))?
            .contiguous()?;
        let y = candle_nn::ops::pixel_shuffle(&y, self.patch)?;
        Ok(y.permute((0, 2, 3, 1))?.contiguous()?)
    }
}

/// MoGe's normalised view-plane uv grid (1, 2, h, w) for an image of aspect ratio `ar` = W/H.
pub fn uv_grid(h: usize, w: usize, ar: f64, device: &Device) -> Result<Tensor> {
    let span_x = ar / (1.0 + ar * ar).sqrt();
    let span_y = 1.0 / (1.0 + ar * ar).sqrt();
    let lin = |n: usize, span: f64| -> Vec<f64> {
        let lim = span * (n as f64 - 1.0) / n as f64;
        (0..n)
            .map(|i| {
                if n == 1 {
                    -lim
                } else {
                    -lim + 2.0 * lim * i as f64 / (n as f64 - 1.0)
                }
            })
            .collect()
    };
    let (u, v) = (lin(w, span_x), lin(h, span_y));
    let mut data = Vec::with_capacity(2 * h * w);
    for _ in 0..h {
        data.extend(u.iter().map(|&x| x as f32));
    }
    for &y in &v {
        data.extend(std::iter::repeat_n(y as f32, w));
    }
    Ok(Tensor::from_vec(data, (1, 2, h, w), device)?)
}

/// `x + layers(x)`: GroupNorm(1) → ReLU → conv3×3 (C→2C) → GroupNorm(2C/32) → ReLU → conv3×3.
struct ResidualConvBlock {
    norm0: GroupNorm,
    conv2: Conv3x3,
    norm3: GroupNorm,
    conv5: Conv3x3,
}

impl ResidualConvBlock {
    fn load(p: &mut Params, c: usize) -> Result<Self> {
        let hidden = 2 * c;
        let mut l = p.pp("layers");
        Ok(Self {
            norm0: group_norm(&mut l, "0", c, 1)?,
            conv2: Conv3x3::load(&mut l, "2", c, hidden)?,
            norm3: group_norm(&mut l, "3", hidden, (hidden / 32).max(1))?,
            conv5: Conv3x3::load(&mut l, "5", hidden, c)?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = self.norm0.forward(x)?.relu()?;
        let y = self.conv2.forward_replicate(&y)?;
        let y = self.norm3.forward(&y)?.relu()?;
        let y = self.conv5.forward_replicate(&y)?;
        Ok((x + y)?)
    }
}

struct UpsampleStage {
    up: ConvTransposeStrided,
    conv: Conv3x3,
    res: Vec<Arc<ResidualConvBlock>>,
}

/// An output branch at the image's resolution: conv3×3 → ReLU → conv1×1.
struct OutputBranch {
    conv: Conv3x3,
    project: Conv1x1,
}

impl OutputBranch {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = self.conv.forward_replicate(x)?.relu()?;
        self.project.forward(&y)
    }
}

/// The conv head: three ×2 upsampling stages with uv channels, bilinear resize to the image,
/// then one output branch per output group.
pub struct ConvHead {
    stages: Vec<UpsampleStage>,
    outputs: Vec<Arc<OutputBranch>>,
    /// Set by [`Self::recompute_blocks`].
    recompute: Option<RecomputedGrads>,
}

impl ConvHead {
    pub fn load(
        p: &mut Params,
        name: &str,
        cfg: &ConvHeadConfig,
        dim_out: &[usize],
    ) -> Result<Self> {
        let mut s = p.pp(name);
        let mut stages = Vec::new();
        let mut cin = cfg.dim_proj;
        for (i, &cout) in cfg.dim_upsample.iter().enumerate() {
            let mut st = s.pp("upsample_blocks").into_pp(i);
            let mut first = st.pp(0);
            let up = ConvTransposeStrided::load(&mut first, "0", cin + 2, cout, 2)?;
            let conv = Conv3x3::load(&mut first, "1", cout, cout)?;
            let mut res = Vec::new();
            for r in 0..cfg.num_res_blocks {
                res.push(Arc::new(ResidualConvBlock::load(&mut st.pp(r + 1), cout)?));
            }
            stages.push(UpsampleStage { up, conv, res });
            cin = cout;
        }
        let mut outputs = Vec::new();
        for (k, &d) in dim_out.iter().enumerate() {
            let mut o = s.pp("output_block").into_pp(k);
            let conv = Conv3x3::load(&mut o, "0", cin + 2, cfg.last_conv_channels)?;
            let project = Conv1x1::load(&mut o, "2", cfg.last_conv_channels, d)?;
            outputs.push(Arc::new(OutputBranch { conv, project }));
        }
        Ok(Self {
            stages,
            outputs,
            recompute: None,
        })
    }

    /// Gradient checkpointing of the residual blocks and the output branches (training):
    /// they run at 2×–16× the token resolution, and each 3×3 convolution's differentiable path
    /// keeps its shifted copies and column matrix for the backward pass, so they held most of
    /// a checkpointed step's activations. See [`crate::Network::recompute_blocks`].
    pub fn recompute_blocks(&mut self, sink: RecomputedGrads) {
        self.recompute = Some(sink);
    }

    /// `tokens` (B·N, h·w, C) for an image of H×W → one (B·N, d_k, H, W) map per output group.
    /// Stage outputs are recorded as `name.stage_s.*` with shape (B, N, …) when `views` = (B, N).
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        tokens: &Tensor,
        h: usize,
        w: usize,
        image_hw: (usize, usize),
        views: (usize, usize),
        name: &str,
        trace: &mut Trace,
    ) -> Result<Vec<Tensor>> {
        let (bn, _, c) = tokens.dims3()?;
        let (hh, ww) = image_hw;
        let ar = ww as f64 / hh as f64;
        let dev = tokens.device().clone();
        let with_uv = |x: &Tensor| -> Result<Tensor> {
            let (_, _, xh, xw) = x.dims4()?;
            let uv = uv_grid(xh, xw, ar, &dev)?.broadcast_as((bn, 2, xh, xw))?;
            Ok(Tensor::cat(&[x, &uv], 1)?)
        };
        let to_views = |x: &Tensor| -> candle_core::Result<Tensor> {
            let (_, c, a, b) = x.dims4()?;
            x.reshape((views.0, views.1, c, a, b))
        };
        let mut x = tokens
            .transpose(1, 2)?
            .reshape((bn, c, h, w))?
            .contiguous()?;
        for (i, st) in self.stages.iter().enumerate() {
            x = st.up.forward(&with_uv(&x)?)?;
            x = st.conv.forward_replicate(&x)?;
            if i == 0 {
                trace.put(format!("{name}.stage_{i}.upsampler"), || to_views(&x))?;
            }
            for r in &st.res {
                let r = Arc::clone(r);
                x = run_block(self.recompute.as_ref(), &x, move |x| r.forward(x))?;
            }
            trace.put(format!("{name}.stage_{i}.out"), || to_views(&x))?;
        }
        let x = with_uv(&crate::resample::upsample_bilinear(&x, hh, ww)?)?;
        let mut outs = Vec::with_capacity(self.outputs.len());
        for branch in &self.outputs {
            let branch = Arc::clone(branch);
            outs.push(run_block(self.recompute.as_ref(), &x, move |x| {
                branch.forward(x)
            })?);
        }
        Ok(outs)
    }
}

struct ResConv {
    c1: Linear,
    c2: Linear,
    c3: Linear,
}

pub struct CameraHead {
    res: Vec<ResConv>,
    mlp0: Linear,
    mlp2: Linear,
    fc_t: Linear,
    fc_rot: Linear,
}

/// Raw camera-head outputs of every view.
pub struct CameraRaw {
    /// (B·N, 3)
    pub t: Tensor,
    /// (B·N, 9)
    pub rot: Tensor,
}

impl CameraHead {
    pub fn load(p: &mut Params, cfg: &CameraHeadConfig) -> Result<Self> {
        let d = cfg.dim;
        let mut res = Vec::new();
        for i in 0..cfg.num_res_conv_blocks {
            let mut r = p.pp("res_conv").into_pp(i);
            res.push(ResConv {
                c1: linear(&mut r, "res_conv1", d, d)?,
                c2: linear(&mut r, "res_conv2", d, d)?,
                c3: linear(&mut r, "res_conv3", d, d)?,
            });
        }
        let mut m = p.pp("more_mlps");
        let mlp0 = linear(&mut m, "0", d, d)?;
        let mlp2 = linear(&mut m, "2", d, d)?;
        let fc_t = linear(p, "fc_t", d, 3)?;
        let fc_rot = linear(p, "fc_rot", d, 9)?;
        Ok(Self {
            res,
            mlp0,
            mlp2,
            fc_t,
            fc_rot,
        })
    }

    /// `tokens` (B·N, h·w, C) patch tokens of the camera decoder.
    pub fn forward(&self, tokens: &Tensor) -> Result<CameraRaw> {
        let mut x = tokens.clone();
        for r in &self.res {
            let y =
                r.c3.forward(&r.c2.forward(&r.c1.forward(&x)?.relu()?)?.relu()?)?
                    .relu()?;
            x = (x + y)?;
        }
        let pooled = x.mean(1)?;
        let f = self
            .mlp2
            .forward(&self.mlp0.forward(&pooled)?.relu()?)?
            .relu()?;
        Ok(CameraRaw {
            t: self.fc_t.forward(&f)?,
            rot: self.fc_rot.forward(&f)?,
        })
    }
}

pub use crate::so3_projection::rotation_from_raw;
