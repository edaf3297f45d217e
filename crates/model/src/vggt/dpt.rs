//! VGGT's DPT heads (after "Vision Transformers for Dense Prediction"): four block pairs'
//! patch tokens become feature maps at ×4, ×2, ×1 and ×½ the patch grid, are fused from the
//! coarsest up by residual convolution units with bilinear upsampling (`align_corners=True`),
//! resized to the image and turned into a value and a confidence per pixel. Sinusoidal
//! embeddings of the view-plane uv grid are added to the projected maps and the final map.

use crate::bilinear_cpu::resize_bilinear;
use crate::error::Result;
use crate::heads::uv_grid;
use crate::layers::{
    conv2d, layer_norm, Conv1x1, Conv2d, Conv3x3, ConvTransposeStrided, LayerNorm, TORCH_LN_EPS,
};
use crate::params::Params;
use crate::trace::Trace;
use crate::vggt::aggregator::Aggregated;
use crate::vggt::config::DptConfig;
use candle_core::{Device, Module, Tensor, D};
use std::collections::HashMap;
use std::sync::Mutex;

/// How a head turns its first output channels into values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    /// exp (the depth head).
    Exp,
    /// sign(y)·(exp|y| − 1) (the point head).
    InverseLog,
}

/// The scale of the uv embeddings added to the maps.
const POS_EMBED_RATIO: f32 = 0.1;
/// The base frequency of those embeddings.
const POS_EMBED_OMEGA: f64 = 100.0;

/// How each projected map reaches its scale.
enum Resize {
    Up(ConvTransposeStrided),
    Same,
    Down(Conv2d),
}

impl Resize {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(match self {
            Resize::Up(c) => c.forward(x)?,
            Resize::Same => x.clone(),
            Resize::Down(c) => c.forward(x)?,
        })
    }
}

/// relu → conv3×3 → relu → conv3×3, plus the input. The reference's ReLU works in place, so
/// the input it adds back is already rectified: the unit computes relu(x) + f(relu(x)).
struct ResidualConvUnit {
    conv1: Conv3x3,
    conv2: Conv3x3,
}

impl ResidualConvUnit {
    fn load(p: &mut Params, name: &str, c: usize) -> Result<Self> {
        let mut s = p.pp(name);
        Ok(Self {
            conv1: Conv3x3::load(&mut s, "conv1", c, c)?,
            conv2: Conv3x3::load(&mut s, "conv2", c, c)?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let x = x.relu()?;
        let y = self
            .conv2
            .forward_zeros(&self.conv1.forward_zeros(&x)?.relu()?)?;
        Ok((y + x)?)
    }
}

/// Adds the skip map through one unit (all but the coarsest), refines, upsamples, projects.
struct FusionBlock {
    out_conv: Conv1x1,
    skip_unit: Option<ResidualConvUnit>,
    unit: ResidualConvUnit,
}

impl FusionBlock {
    fn load(p: &mut Params, name: &str, c: usize, has_skip: bool) -> Result<Self> {
        let mut s = p.pp(name);
        let out_conv = Conv1x1::load(&mut s, "out_conv", c, c)?;
        let skip_unit = if has_skip {
            Some(ResidualConvUnit::load(&mut s, "resConfUnit1", c)?)
        } else {
            None
        };
        let unit = ResidualConvUnit::load(&mut s, "resConfUnit2", c)?;
        Ok(Self {
            out_conv,
            skip_unit,
            unit,
        })
    }

    /// `size`: the next finer map's (h, w); `None` doubles.
    fn forward(
        &self,
        x: &Tensor,
        skip: Option<&Tensor>,
        size: Option<(usize, usize)>,
    ) -> Result<Tensor> {
        let mut out = x.clone();
        if let (Some(unit), Some(skip)) = (&self.skip_unit, skip) {
            out = (out + unit.forward(skip)?)?;
        }
        let out = self.unit.forward(&out)?;
        let (_, _, h, w) = out.dims4()?;
        let (th, tw) = size.unwrap_or((2 * h, 2 * w));
        let out = resize_bilinear(&out, th, tw, true)?;
        self.out_conv.forward(&out)
    }
}

pub struct DptHead {
    name: String,
    cfg: DptConfig,
    patch: usize,
    activation: Activation,
    norm: LayerNorm,
    projects: Vec<Conv1x1>,
    resize: Vec<Resize>,
    layer_rn: Vec<Conv3x3>,
    refine: Vec<FusionBlock>,
    output_conv1: Conv3x3,
    output_conv2a: Conv3x3,
    output_conv2b: Conv1x1,
    /// uv embeddings by (channels, h, w, image H, image W); they depend on nothing else.
    embed_cache: Mutex<HashMap<[usize; 5], Tensor>>,
}

impl DptHead {
    /// `name`: `depth_head` or `point_head`; `output_dim` counts the values and the
    /// confidence.
    pub fn load(
        p: &mut Params,
        name: &str,
        dim_in: usize,
        cfg: &DptConfig,
        patch: usize,
        output_dim: usize,
        activation: Activation,
    ) -> Result<Self> {
        let mut s = p.pp(name);
        let oc = &cfg.out_channels;
        let norm = layer_norm(&mut s, "norm", dim_in, TORCH_LN_EPS)?;
        let projects = (0..4)
            .map(|j| Conv1x1::load(&mut s.pp("projects"), &j.to_string(), dim_in, oc[j]))
            .collect::<Result<Vec<_>>>()?;
        let mut r = s.pp("resize_layers");
        let resize = vec![
            Resize::Up(ConvTransposeStrided::load(&mut r, "0", oc[0], oc[0], 4)?),
            Resize::Up(ConvTransposeStrided::load(&mut r, "1", oc[1], oc[1], 2)?),
            Resize::Same,
            Resize::Down(conv2d(&mut r, "3", [oc[3], oc[3], 3], 2, 1)?),
        ];
        let f = cfg.features;
        let mut sc = s.pp("scratch");
        let layer_rn = (0..4)
            .map(|j| Conv3x3::load_with(&mut sc, &format!("layer{}_rn", j + 1), oc[j], f, false))
            .collect::<Result<Vec<_>>>()?;
        // refinenet1..3 fuse a skip map; refinenet4 starts from the coarsest map alone.
        let refine = (1..=4)
            .map(|k| FusionBlock::load(&mut sc, &format!("refinenet{k}"), f, k != 4))
            .collect::<Result<Vec<_>>>()?;
        let output_conv1 = Conv3x3::load(&mut sc, "output_conv1", f, f / 2)?;
        let mut oc2 = sc.pp("output_conv2");
        let output_conv2a = Conv3x3::load(&mut oc2, "0", f / 2, cfg.head_features_2)?;
        let output_conv2b = Conv1x1::load(&mut oc2, "2", cfg.head_features_2, output_dim)?;
        Ok(Self {
            name: name.to_string(),
            cfg: cfg.clone(),
            patch,
            activation,
            norm,
            projects,
            resize,
            layer_rn,
            refine,
            output_conv1,
            output_conv2a,
            output_conv2b,
            embed_cache: Mutex::new(HashMap::new()),
        })
    }

    /// `x` (B, C, h, w) plus 0.1 × the sinusoidal embedding of its uv grid, for an image of
    /// `image` (H, W).
    fn add_pos_embed(&self, x: &Tensor, image: (usize, usize)) -> Result<Tensor> {
        let (_, c, h, w) = x.dims4()?;
        let key = [c, h, w, image.0, image.1];
        let embed = {
            let mut cache = self.embed_cache.lock().unwrap_or_else(|e| e.into_inner());
            match cache.get(&key) {
                Some(t) => t.clone(),
                None => {
                    let t = uv_embedding(c, h, w, image, x.device())?;
                    cache.insert(key, t.clone());
                    t
                }
            }
        };
        Ok(x.broadcast_add(&embed)?)
    }

    /// Values (B, S, H, W, output_dim − 1) and confidences (B, S, H, W) of every frame.
    pub fn forward(
        &self,
        agg: &Aggregated,
        (b, s, hh, ww): (usize, usize, usize, usize),
        trace: &mut Trace,
    ) -> Result<(Tensor, Tensor)> {
        let (h, w) = (hh / self.patch, ww / self.patch);
        let name = &self.name;
        let mut maps = Vec::with_capacity(4);
        for (j, idx) in self.cfg.intermediate_layer_idx.iter().enumerate() {
            let tokens = agg
                .layers
                .get(idx)
                .ok_or_else(|| crate::ModelError::Input {
                    name: name.clone(),
                    reason: format!("the output of block {idx} was not kept"),
                })?;
            let (_, _, p, d) = tokens.dims4()?;
            let x = tokens
                .narrow(2, agg.patch_start, p - agg.patch_start)?
                .reshape((b * s, h * w, d))?;
            let x = self
                .norm
                .forward(&x)?
                .transpose(1, 2)?
                .reshape((b * s, d, h, w))?;
            let x = self.projects[j].forward(&x)?;
            let x = self.add_pos_embed(&x, (hh, ww))?;
            let x = self.resize[j].forward(&x)?;
            trace.put(format!("{name}.layer_{j}"), || Ok(x.clone()))?;
            maps.push(x);
        }
        let rn: Vec<Tensor> = maps
            .iter()
            .zip(&self.layer_rn)
            .map(|(m, conv)| conv.forward_zeros(m))
            .collect::<Result<_>>()?;
        let size = |t: &Tensor| -> Result<(usize, usize)> {
            let (_, _, h, w) = t.dims4()?;
            Ok((h, w))
        };
        let out = self.refine[3].forward(&rn[3], None, Some(size(&rn[2])?))?;
        let out = self.refine[2].forward(&out, Some(&rn[2]), Some(size(&rn[1])?))?;
        let out = self.refine[1].forward(&out, Some(&rn[1]), Some(size(&rn[0])?))?;
        let out = self.refine[0].forward(&out, Some(&rn[0]), None)?;
        let out = self.output_conv1.forward_zeros(&out)?;
        trace.put(format!("{name}.fused"), || Ok(out.clone()))?;
        let out = resize_bilinear(&out, h * self.patch, w * self.patch, true)?;
        let out = self.add_pos_embed(&out, (hh, ww))?;
        let raw = self
            .output_conv2b
            .forward(&self.output_conv2a.forward_zeros(&out)?.relu()?)?;
        trace.put(format!("{name}.raw"), || Ok(raw.clone()))?;
        let channels = raw.dim(1)?;
        let fmap = raw.permute((0, 2, 3, 1))?; // (B·S, H, W, C)
        let values = fmap.narrow(D::Minus1, 0, channels - 1)?;
        let values = match self.activation {
            Activation::Exp => values.exp()?,
            Activation::InverseLog => {
                let magnitude = (values.abs()?.exp()? - 1.0)?;
                (values.sign()? * magnitude)?
            }
        };
        let conf = (fmap.narrow(D::Minus1, channels - 1, 1)?.exp()? + 1.0)?;
        let values = values.contiguous()?.reshape((b, s, hh, ww, channels - 1))?;
        let conf = conf.contiguous()?.reshape((b, s, hh, ww))?;
        Ok((values, conf))
    }
}

/// (1, C, h, w): channels [sin(u·ω), cos(u·ω), sin(v·ω), cos(v·ω)] with ω_k = 100^(−k/(C/4)),
/// k < C/4, over the normalised uv grid of the map, times 0.1. The reference evaluates the
/// sinusoids in f64 from the f32 grid.
fn uv_embedding(
    c: usize,
    h: usize,
    w: usize,
    (image_h, image_w): (usize, usize),
    device: &Device,
) -> Result<Tensor> {
    let uv: Vec<f32> = uv_grid(h, w, image_w as f64 / image_h as f64, &Device::Cpu)?
        .flatten_all()?
        .to_vec1()?;
    let (u, v) = uv.split_at(h * w);
    let quarter = c / 4;
    let omega: Vec<f64> = (0..quarter)
        .map(|k| 1.0 / POS_EMBED_OMEGA.powf(k as f64 / quarter as f64))
        .collect();
    let mut data = vec![0f32; c * h * w];
    for (axis, coords) in [u, v].into_iter().enumerate() {
        for (k, &om) in omega.iter().enumerate() {
            for (i, &x) in coords.iter().enumerate() {
                let a = x as f64 * om;
                let base = 2 * quarter * axis;
                data[(base + k) * h * w + i] = a.sin() as f32 * POS_EMBED_RATIO;
                data[(base + quarter + k) * h * w + i] = a.cos() as f32 * POS_EMBED_RATIO;
            }
        }
    }
    Ok(Tensor::from_vec(data, (1, c, h, w), device)?)
}
