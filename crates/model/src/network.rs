//! One configurable network for the three variants: the shared trunk (DINOv2 encoder, prior
//! embeddings, alternating frame/global decoder), the variant's heads and the final outputs.

use crate::blocks::{BlockOptions, HeadDecoder, MetricDecoder, RopeBlock};
use crate::config::{ModelConfig, Variant, WorldMlpConfig};
use crate::error::{ModelError, Result};
use crate::heads::{CameraHead, ConvHead, LinearPts3d};
use crate::layers::{linear, Linear, PatchEmbed};
use crate::params::Params;
use crate::pose_inject::PoseInjectBlock;
use crate::priors::{
    mean_positive, normalize_pi3x_poses, ray_map, rotation_6d, world_normalization,
};
use crate::recompute::{run_block, RecomputedGrads};
use crate::rope::{Positions, Rope2d};
use crate::trace::Trace;
use crate::vit::Vit;
use candle_core::{DType, Device, Module, Tensor, D};
use nalgebra::{Matrix3, Matrix4, Vector3};
use std::collections::BTreeMap;
use std::sync::Arc;

/// Inputs of one forward pass, named as in the parity fixtures. Masks are per view, row-major
/// over (B, N); a prior given without a mask is used on every view.
#[derive(Clone, Debug)]
pub struct Inputs {
    /// (B, N, 3, H, W) RGB in [0, 1]; H and W multiples of the patch size.
    pub imgs: Tensor,
    /// (B, N, 3, 3) pinhole K in pixels of the H×W input.
    pub intrinsics: Option<Tensor>,
    /// (B, N, H, W) z-depth, 0 = invalid.
    pub depths: Option<Tensor>,
    /// (B, N, 4, 4) camera-to-world, OpenCV axes (Pi3X).
    pub poses_c2w: Option<Tensor>,
    /// (B, N, 3) camera centres in the world frame (GeoFF3D).
    pub world_translations: Option<Tensor>,
    /// (B, N, 3, 3) camera-to-world rotations, OpenCV axes (GeoFF3D).
    pub world_rotations: Option<Tensor>,
    pub mask_depth: Option<Vec<bool>>,
    pub mask_ray: Option<Vec<bool>>,
    pub mask_pose: Option<Vec<bool>>,
    pub mask_world_translation: Option<Vec<bool>>,
    pub mask_world_rotation: Option<Vec<bool>>,
}

impl Inputs {
    /// The names of the priors given (tensors and masks), in field order.
    pub fn prior_names(&self) -> Vec<&'static str> {
        [
            ("intrinsics", self.intrinsics.is_some()),
            ("depths", self.depths.is_some()),
            ("poses_c2w", self.poses_c2w.is_some()),
            ("world_translations", self.world_translations.is_some()),
            ("world_rotations", self.world_rotations.is_some()),
            ("mask_depth", self.mask_depth.is_some()),
            ("mask_ray", self.mask_ray.is_some()),
            ("mask_pose", self.mask_pose.is_some()),
            (
                "mask_world_translation",
                self.mask_world_translation.is_some(),
            ),
            ("mask_world_rotation", self.mask_world_rotation.is_some()),
        ]
        .into_iter()
        .filter_map(|(name, given)| given.then_some(name))
        .collect()
    }

    pub fn images_only(imgs: Tensor) -> Self {
        Self {
            imgs,
            intrinsics: None,
            depths: None,
            poses_c2w: None,
            world_translations: None,
            world_rotations: None,
            mask_depth: None,
            mask_ray: None,
            mask_pose: None,
            mask_world_translation: None,
            mask_world_rotation: None,
        }
    }
}

/// Final outputs (fixture names): `points`, `local_points`, `conf`, `camera_poses`, and per
/// variant `rays`, `metric`, `world_translation_center`, `world_translation_scale`.
pub type Outputs = BTreeMap<String, Tensor>;

struct WorldMlp {
    l0: Linear,
    l2: Linear,
}

impl WorldMlp {
    fn load(p: &mut Params, name: &str, c: &WorldMlpConfig) -> Result<Self> {
        let mut s = p.pp(name).into_pp("net");
        Ok(Self {
            l0: linear(&mut s, "0", c.in_dim, c.hidden_dim)?,
            l2: linear(&mut s, "2", c.hidden_dim, c.out_dim)?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(self
            .l2
            .forward(&crate::gelu::gelu_erf(&self.l0.forward(x)?)?)?)
    }
}

enum PointHeads {
    Linear {
        point: LinearPts3d,
        conf: LinearPts3d,
    },
    Conv {
        point: ConvHead,
        conf: ConvHead,
    },
}

/// A loaded network.
pub struct Network {
    pub cfg: ModelConfig,
    variant: Variant,
    device: Device,
    register_token: Tensor,
    depth_emb: Option<Tensor>,
    metric_token: Option<Tensor>,
    image_mean: Tensor,
    image_std: Tensor,
    encoder: Vit,
    decoder: Vec<Arc<RopeBlock>>,
    depth_encoder: Option<Vit>,
    ray_embed: Option<PatchEmbed>,
    pose_inject: Vec<PoseInjectBlock>,
    point_decoder: HeadDecoder,
    conf_decoder: HeadDecoder,
    camera_decoder: HeadDecoder,
    heads: PointHeads,
    camera_head: CameraHead,
    metric_decoder: Option<MetricDecoder>,
    metric_head: Option<Linear>,
    world_translation: Option<WorldMlp>,
    world_rotation: Option<WorldMlp>,
    /// Set by [`Self::recompute_blocks`].
    recompute: Option<RecomputedGrads>,
}

fn missing(what: &str) -> ModelError {
    ModelError::Input {
        name: "config".into(),
        reason: format!("{what} is missing from the config"),
    }
}

impl Network {
    /// Build the network, asking `p` for every parameter in the reference `state_dict()` order.
    pub fn load(cfg: &ModelConfig, p: &mut Params, device: &Device) -> Result<Self> {
        let variant = cfg.variant();
        let conv = variant != Variant::Pi3;
        let d = cfg.decoder.dim;
        let register_token = p.get(
            "register_token",
            &[1, 1, cfg.decoder.num_register_tokens, d],
        )?;
        let depth_emb = if conv {
            Some(p.get("depth_emb", &[1, 1, d])?)
        } else {
            None
        };
        let metric_token = match (variant, &cfg.metric_decoder) {
            (Variant::Pi3x, Some(m)) => Some(p.get("metric_token", &[1, 1, m.in_dim])?),
            _ => None,
        };
        let image_mean = p.get("image_mean", &[1, 3, 1, 1])?;
        let image_std = p.get("image_std", &[1, 3, 1, 1])?;
        let encoder = Vit::load(&mut p.pp("encoder"), &cfg.encoder, false)?;
        let mut decoder = Vec::with_capacity(cfg.decoder.depth);
        for i in 0..cfg.decoder.depth {
            decoder.push(Arc::new(RopeBlock::load(
                &mut p.pp("decoder").pp(i),
                d,
                cfg.decoder.num_heads,
                cfg.decoder.mlp_hidden,
                BlockOptions::PI3_DECODER,
            )?));
        }
        let (mut depth_encoder, mut ray_embed) = (None, None);
        if conv {
            let dc = cfg
                .depth_encoder
                .as_ref()
                .ok_or_else(|| missing("depth_encoder"))?;
            depth_encoder = Some(Vit::load(&mut p.pp("depth_encoder"), dc, true)?);
            let rc = cfg.ray_embed.as_ref().ok_or_else(|| missing("ray_embed"))?;
            ray_embed = Some(PatchEmbed::load(
                p,
                "ray_embed",
                rc.in_chans,
                rc.embed_dim,
                rc.patch_size,
            )?);
        }
        let mut pose_inject = Vec::new();
        if variant == Variant::Pi3x {
            let pc = cfg
                .pose_inject
                .as_ref()
                .ok_or_else(|| missing("pose_inject"))?;
            for i in 0..pc.after_blocks.len() {
                pose_inject.push(PoseInjectBlock::load(
                    &mut p.pp("pose_inject_blk").pp(i),
                    pc,
                )?);
            }
        }
        let point_decoder = HeadDecoder::load(&mut p.pp("point_decoder"), &cfg.point_decoder)?;
        let patch = cfg.encoder.patch_size;
        let conv_parts =
            |p: &mut Params, name: &str, dim_out: &Option<Vec<usize>>| -> Result<ConvHead> {
                let cc = cfg.conv_head.as_ref().ok_or_else(|| missing("conv_head"))?;
                ConvHead::load(
                    p,
                    name,
                    cc,
                    dim_out.as_deref().ok_or_else(|| missing("head dim_out"))?,
                )
            };
        let (heads, camera_decoder, camera_head, metric_decoder, metric_head, conf_decoder);
        if conv {
            let point = conv_parts(p, "point_head", &cfg.point_head_dim_out)?;
            camera_decoder = HeadDecoder::load(&mut p.pp("camera_decoder"), &cfg.camera_decoder)?;
            camera_head = CameraHead::load(&mut p.pp("camera_head"), &cfg.camera_head)?;
            if variant == Variant::Pi3x {
                let mc = cfg
                    .metric_decoder
                    .as_ref()
                    .ok_or_else(|| missing("metric_decoder"))?;
                metric_decoder = Some(MetricDecoder::load(&mut p.pp("metric_decoder"), mc)?);
                metric_head = Some(linear(p, "metric_head", mc.out_dim, 1)?);
            } else {
                metric_decoder = None;
                metric_head = None;
            }
            conf_decoder = HeadDecoder::load(&mut p.pp("conf_decoder"), &cfg.conf_decoder)?;
            let conf = conv_parts(p, "conf_head", &cfg.conf_head_dim_out)?;
            heads = PointHeads::Conv { point, conf };
        } else {
            let point = LinearPts3d::load(p, "point_head", cfg.point_decoder.out_dim, 3, patch)?;
            conf_decoder = HeadDecoder::load(&mut p.pp("conf_decoder"), &cfg.conf_decoder)?;
            let conf = LinearPts3d::load(p, "conf_head", cfg.conf_decoder.out_dim, 1, patch)?;
            camera_decoder = HeadDecoder::load(&mut p.pp("camera_decoder"), &cfg.camera_decoder)?;
            camera_head = CameraHead::load(&mut p.pp("camera_head"), &cfg.camera_head)?;
            heads = PointHeads::Linear { point, conf };
            metric_decoder = None;
            metric_head = None;
        }
        let (mut world_translation, mut world_rotation) = (None, None);
        if variant == Variant::Geoff3d {
            let tc = cfg
                .world_translation_encoder
                .as_ref()
                .ok_or_else(|| missing("world_translation_encoder"))?;
            world_translation = Some(WorldMlp::load(p, "world_translation_encoder", tc)?);
            let rc = cfg
                .world_rotation_encoder
                .as_ref()
                .ok_or_else(|| missing("world_rotation_encoder"))?;
            world_rotation = Some(WorldMlp::load(p, "world_rotation_encoder", rc)?);
        }
        Ok(Self {
            cfg: cfg.clone(),
            variant,
            device: device.clone(),
            register_token,
            depth_emb,
            metric_token,
            image_mean,
            image_std,
            encoder,
            decoder,
            depth_encoder,
            ray_embed,
            pose_inject,
            point_decoder,
            conf_decoder,
            camera_decoder,
            heads,
            camera_head,
            metric_decoder,
            metric_head,
            world_translation,
            world_rotation,
            recompute: None,
        })
    }

    /// Gradient checkpointing for training, as the reference's strategy "all": every block of
    /// the encoders, of the decoder and of the point and confidence decoders keeps no
    /// activations and is recomputed in the backward pass; so do the conv heads' residual
    /// blocks and output branches (beyond the reference, which keeps theirs: here they held
    /// most of the remaining activations, see [`ConvHead::recompute_blocks`]). The gradients
    /// of those blocks' parameters go to `sink`, not to the graph's store: add them with
    /// [`RecomputedGrads::take`]. The values are the plain network's bit for bit (the same
    /// operations in the same order), the gradients to a few f32 roundings: where three or
    /// more contributions are summed into one gradient, candle's backward pass visits them in
    /// an order that follows the graph around the block (crates/train/tests/compute.rs).
    pub fn recompute_blocks(&mut self, sink: &RecomputedGrads) {
        self.encoder.recompute_blocks(sink.clone());
        if let Some(e) = &mut self.depth_encoder {
            e.recompute_blocks(sink.clone());
        }
        self.point_decoder.recompute_blocks(sink.clone());
        self.conf_decoder.recompute_blocks(sink.clone());
        if let PointHeads::Conv { point, conf } = &mut self.heads {
            point.recompute_blocks(sink.clone());
            conf.recompute_blocks(sink.clone());
        }
        self.recompute = Some(sink.clone());
    }

    pub fn variant(&self) -> Variant {
        self.variant
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Run one forward pass. Intermediates go to `trace` under the fixture names.
    pub fn forward(&self, inp: &Inputs, trace: &mut Trace) -> Result<Outputs> {
        let bad = |name: &str, reason: String| ModelError::Input {
            name: name.into(),
            reason,
        };
        let (b, n, c3, hh, ww) = inp.imgs.dims5().map_err(|e| bad("imgs", e.to_string()))?;
        let patch = self.cfg.encoder.patch_size;
        if c3 != 3 || hh % patch != 0 || ww % patch != 0 || hh == 0 || ww == 0 {
            return Err(bad("imgs", format!("shape ({b}, {n}, {c3}, {hh}, {ww}): need 3 channels and sides that are multiples of {patch}")));
        }
        let (h, w) = (hh / patch, ww / patch);
        let (bn, hw) = (b * n, h * w);
        let dim = self.cfg.decoder.dim;
        let mask_or_all = |m: &Option<Vec<bool>>, name: &str| -> Result<Vec<bool>> {
            match m {
                Some(m) if m.len() == bn => Ok(m.clone()),
                Some(m) => Err(bad(
                    name,
                    format!("{} entries, expected B·N = {bn}", m.len()),
                )),
                None => Ok(vec![true; bn]),
            }
        };
        let mask_tensor = |m: &[bool]| -> Result<Tensor> {
            let v: Vec<f32> = m.iter().map(|&x| if x { 1.0 } else { 0.0 }).collect();
            Ok(Tensor::from_vec(v, (bn, 1, 1), &self.device)?)
        };

        let imgs = inp
            .imgs
            .to_device(&self.device)?
            .to_dtype(DType::F32)?
            .reshape((bn, 3, hh, ww))?;
        let x = imgs
            .broadcast_sub(&self.image_mean)?
            .broadcast_div(&self.image_std)?;
        let mut hidden = self.encoder.forward(&x, "encoder", trace)?; // (BN, hw, C)

        let mut world_centre = vec![Vector3::zeros(); b];
        let mut world_scale = vec![1.0f64; b];
        let mut pi3x_poses = None;
        if self.variant != Variant::Pi3 {
            // GeoFF3D: c_T, s_T first, since s_T also scales the depth prior.
            if self.variant == Variant::Geoff3d {
                if let Some(t) = &inp.world_translations {
                    let mask = mask_or_all(&inp.mask_world_translation, "mask_world_translation")?;
                    let tv: Vec<f32> = t
                        .flatten_all()?
                        .to_vec1()
                        .map_err(|e| bad("world_translations", e.to_string()))?;
                    if tv.len() != bn * 3 {
                        return Err(bad(
                            "world_translations",
                            format!("{} values, expected (B, N, 3)", tv.len()),
                        ));
                    }
                    let ts: Vec<Vector3<f64>> = tv
                        .chunks(3)
                        .map(|c| Vector3::new(c[0] as f64, c[1] as f64, c[2] as f64))
                        .collect();
                    let mut input = vec![0f32; bn * 3];
                    for bi in 0..b {
                        let (c, s) = world_normalization(
                            &ts[bi * n..(bi + 1) * n],
                            &mask[bi * n..(bi + 1) * n],
                        );
                        world_centre[bi] = c;
                        world_scale[bi] = s;
                        for vi in 0..n {
                            let k = bi * n + vi;
                            if mask[k] {
                                let v = (ts[k] - c) / s;
                                input[3 * k..3 * k + 3]
                                    .copy_from_slice(&[v.x as f32, v.y as f32, v.z as f32]);
                            }
                        }
                    }
                    let input = Tensor::from_vec(input, (b, n, 3), &self.device)?;
                    trace.put("world_translation_encoder.input", || Ok(input.clone()))?;
                    let mlp = self
                        .world_translation
                        .as_ref()
                        .ok_or_else(|| missing("world_translation_encoder"))?;
                    let out = mlp.forward(&input)?;
                    trace.put("world_translation_encoder.out", || Ok(out.clone()))?;
                    let add = out
                        .reshape((bn, 1, dim))?
                        .broadcast_mul(&mask_tensor(&mask)?)?;
                    hidden = hidden.broadcast_add(&add)?;
                }
                if let Some(r) = &inp.world_rotations {
                    let mask = mask_or_all(&inp.mask_world_rotation, "mask_world_rotation")?;
                    let rv: Vec<f32> = r
                        .flatten_all()?
                        .to_vec1()
                        .map_err(|e| bad("world_rotations", e.to_string()))?;
                    if rv.len() != bn * 9 {
                        return Err(bad(
                            "world_rotations",
                            format!("{} values, expected (B, N, 3, 3)", rv.len()),
                        ));
                    }
                    let mut input = vec![0f32; bn * 6];
                    for k in 0..bn {
                        if mask[k] {
                            let m = Matrix3::from_fn(|i, j| rv[9 * k + 3 * i + j] as f64);
                            for (slot, v) in input[6 * k..6 * k + 6].iter_mut().zip(rotation_6d(&m))
                            {
                                *slot = v as f32;
                            }
                        }
                    }
                    let input = Tensor::from_vec(input, (b, n, 6), &self.device)?;
                    trace.put("world_rotation_encoder.input", || Ok(input.clone()))?;
                    let mlp = self
                        .world_rotation
                        .as_ref()
                        .ok_or_else(|| missing("world_rotation_encoder"))?;
                    let out = mlp.forward(&input)?;
                    trace.put("world_rotation_encoder.out", || Ok(out.clone()))?;
                    let add = out
                        .reshape((bn, 1, dim))?
                        .broadcast_mul(&mask_tensor(&mask)?)?;
                    hidden = hidden.broadcast_add(&add)?;
                }
            }
            if let Some(k) = &inp.intrinsics {
                let mask = mask_or_all(&inp.mask_ray, "mask_ray")?;
                let kv: Vec<f32> = k
                    .flatten_all()?
                    .to_vec1()
                    .map_err(|e| bad("intrinsics", e.to_string()))?;
                if kv.len() != bn * 9 {
                    return Err(bad(
                        "intrinsics",
                        format!("{} values, expected (B, N, 3, 3)", kv.len()),
                    ));
                }
                let mut rays = Vec::with_capacity(bn * 2 * hh * ww);
                for v in 0..bn {
                    let km = Matrix3::from_fn(|i, j| kv[9 * v + 3 * i + j] as f64);
                    rays.extend(ray_map(&km, hh, ww).ok_or_else(|| {
                        bad("intrinsics", format!("view {v}: K is not invertible"))
                    })?);
                }
                let rays = Tensor::from_vec(rays, (bn, 2, hh, ww), &self.device)?;
                trace.put("ray_embed.input", || rays.reshape((b, n, 2, hh, ww)))?;
                let emb = self
                    .ray_embed
                    .as_ref()
                    .ok_or_else(|| missing("ray_embed"))?
                    .forward(&rays)?;
                trace.put("ray_embed.out", || emb.reshape((b, n, hw, dim)))?;
                hidden = (hidden + emb.broadcast_mul(&mask_tensor(&mask)?)?)?;
            }
            let mask_depth = mask_or_all(&inp.mask_depth, "mask_depth")?;
            let mut depth_factor = vec![1.0f64; b];
            if let Some(dep) = &inp.depths {
                let dv: Vec<f32> = dep
                    .flatten_all()?
                    .to_vec1()
                    .map_err(|e| bad("depths", e.to_string()))?;
                if dv.len() != bn * hh * ww {
                    return Err(bad(
                        "depths",
                        format!(
                            "{} values, expected (B, N, H, W) = ({b}, {n}, {hh}, {ww})",
                            dv.len()
                        ),
                    ));
                }
                let per_elem = n * hh * ww;
                let mut input = vec![0f32; bn * 2 * hh * ww];
                for bi in 0..b {
                    let factor = match self.variant {
                        Variant::Geoff3d => world_scale[bi],
                        _ => mean_positive(&dv[bi * per_elem..(bi + 1) * per_elem]).unwrap_or(1.0),
                    };
                    depth_factor[bi] = factor;
                    let inv = (1.0 / factor) as f32;
                    for vi in 0..n {
                        let src = &dv[(bi * n + vi) * hh * ww..(bi * n + vi + 1) * hh * ww];
                        let dst = &mut input
                            [(bi * n + vi) * 2 * hh * ww..(bi * n + vi + 1) * 2 * hh * ww];
                        let (d0, d1) = dst.split_at_mut(hh * ww);
                        for ((a, m), &s) in d0.iter_mut().zip(d1.iter_mut()).zip(src) {
                            // The reference divides in f32.
                            *a = if self.variant == Variant::Geoff3d {
                                s / factor as f32
                            } else {
                                s * inv
                            };
                            *m = if s > 0.0 { 1.0 } else { 0.0 };
                        }
                    }
                }
                let input = Tensor::from_vec(input, (bn, 2, hh, ww), &self.device)?;
                trace.put("depth_encoder.input", || input.reshape((b, n, 2, hh, ww)))?;
                let enc = self
                    .depth_encoder
                    .as_ref()
                    .ok_or_else(|| missing("depth_encoder"))?;
                let de = enc.forward(&input, "depth_encoder", trace)?;
                let emb = self
                    .depth_emb
                    .as_ref()
                    .ok_or_else(|| missing("depth_emb"))?;
                let de = de
                    .broadcast_add(emb)?
                    .broadcast_mul(&mask_tensor(&mask_depth)?)?;
                hidden = (hidden + de)?;
            }
            if self.variant == Variant::Pi3x {
                if let Some(poses) = &inp.poses_c2w {
                    let mask = mask_or_all(&inp.mask_pose, "mask_pose")?;
                    let pv: Vec<f32> = poses
                        .flatten_all()?
                        .to_vec1()
                        .map_err(|e| bad("poses_c2w", e.to_string()))?;
                    if pv.len() != bn * 16 {
                        return Err(bad(
                            "poses_c2w",
                            format!("{} values, expected (B, N, 4, 4)", pv.len()),
                        ));
                    }
                    let mut per_b = Vec::with_capacity(b);
                    let mut norm_flat = Vec::with_capacity(bn * 16);
                    let mut mask_flat = Vec::with_capacity(bn);
                    let mut factors = Vec::with_capacity(b);
                    for bi in 0..b {
                        let ps: Vec<Matrix4<f64>> = (0..n)
                            .map(|vi| {
                                Matrix4::from_fn(|i, j| pv[16 * (bi * n + vi) + 4 * i + j] as f64)
                            })
                            .collect();
                        let uses_depth = inp.depths.is_some()
                            && mask_depth[bi * n..(bi + 1) * n].iter().any(|&m| m);
                        let np = normalize_pi3x_poses(
                            &ps,
                            &mask[bi * n..(bi + 1) * n],
                            depth_factor[bi],
                            uses_depth,
                        );
                        for m in &np.normalized {
                            norm_flat.extend((0..16).map(|k| m[(k / 4, k % 4)] as f32));
                        }
                        mask_flat.extend(np.mask.iter().map(|&m| if m { 1f32 } else { 0.0 }));
                        factors.push(np.factor as f32);
                        per_b.push(np);
                    }
                    trace.put("encode.poses_normalized", || {
                        Tensor::from_vec(norm_flat.clone(), (b, n, 4, 4), &self.device)
                    })?;
                    trace.put("encode.pose_mask_effective", || {
                        Tensor::from_vec(mask_flat.clone(), (b, n), &self.device)
                    })?;
                    trace.put("encode.depth_norm_factor", || {
                        Tensor::from_vec(factors.clone(), b, &self.device)
                    })?;
                    pi3x_poses = Some(per_b);
                } else if inp.depths.is_some() {
                    let f: Vec<f32> = depth_factor.iter().map(|&f| f as f32).collect();
                    trace.put("encode.depth_norm_factor", || {
                        Tensor::from_vec(f.clone(), b, &self.device)
                    })?;
                }
            }
            let name = if self.variant == Variant::Pi3x {
                "encode.hidden_after_priors"
            } else {
                "decode.hidden_after_priors"
            };
            trace.put(name, || hidden.reshape((b, n, hw, dim)))?;
        }

        // Decoder: registers first, then patches; even blocks per frame, odd blocks global.
        let nreg = self.cfg.decoder.num_register_tokens;
        let t = nreg + hw;
        let regs = self.register_token.broadcast_as((b, n, nreg, dim))?;
        let mut x = Tensor::cat(&[regs, hidden.reshape((b, n, hw, dim))?], 2)?;
        trace.put("decoder.input_with_registers", || Ok(x.clone()))?;
        let pos = Positions::view(nreg, h, w);
        let hd = dim / self.cfg.decoder.num_heads;
        let rope_frame = Rope2d::new(self.cfg.decoder.rope_freq, hd, &pos, &self.device)?;
        let rope_global =
            Rope2d::new(self.cfg.decoder.rope_freq, hd, &pos.repeat(n), &self.device)?;
        let inject_after: Vec<usize> = self
            .cfg
            .pose_inject
            .as_ref()
            .map(|p| p.after_blocks.clone())
            .unwrap_or_default();
        let mut last_two: Vec<Tensor> = Vec::new();
        for (i, blk) in self.decoder.iter().enumerate() {
            let (input, rope) = if i % 2 == 0 {
                (x.reshape((bn, t, dim))?, rope_frame.clone())
            } else {
                (x.reshape((b, n * t, dim))?, rope_global.clone())
            };
            let blk = Arc::clone(blk);
            x = run_block(self.recompute.as_ref(), &input, move |x| {
                blk.forward(x, &rope)
            })?
            .reshape((b, n, t, dim))?;
            trace.put(format!("decoder.block_{i}"), || Ok(x.clone()))?;
            if let (Some(k), Some(poses)) = (inject_after.iter().position(|&a| a == i), &pi3x_poses)
            {
                x = self.inject_poses(k, &x, poses, (h, w), trace)?;
                trace.put(format!("decoder.block_{i}.after_pose_inject"), || {
                    Ok(x.clone())
                })?;
            }
            if i + 2 >= self.decoder.len() {
                last_two.push(x.clone());
            }
        }
        let concat = Tensor::cat(&last_two, D::Minus1)?; // (B, N, T, 2C)
        trace.put("decoder.concat", || Ok(concat.clone()))?;

        // Heads, per view.
        let flat = concat.reshape((bn, t, 2 * dim))?;
        let head_rope = |cfg_dim: usize, heads: usize| {
            Rope2d::new(
                self.cfg.decoder.rope_freq,
                cfg_dim / heads,
                &pos,
                &self.device,
            )
        };
        let run_decoder = |dec: &HeadDecoder, name: &str, trace: &mut Trace| -> Result<Tensor> {
            let rope = head_rope(dec.cfg.dim, dec.cfg.num_heads)?;
            let out = dec.forward(&flat, &rope)?;
            trace.put(format!("{name}.out"), || {
                out.reshape((b, n, t, dec.cfg.out_dim))
            })?;
            Ok(out.narrow(1, nreg, hw)?.contiguous()?)
        };
        let point_tokens = run_decoder(&self.point_decoder, "point_decoder", trace)?;
        let conf_tokens = run_decoder(&self.conf_decoder, "conf_decoder", trace)?;
        let camera_tokens = run_decoder(&self.camera_decoder, "camera_decoder", trace)?;

        let cam = self.camera_head.forward(&camera_tokens)?;
        trace.put("camera_head.fc_t_raw", || cam.t.reshape((b, n, 3)))?;
        trace.put("camera_head.fc_rot_raw", || cam.rot.reshape((b, n, 9)))?;
        // In the graph, so that training reaches the camera head.
        let rotation = crate::so3_projection::rotations(&cam.rot)?; // (B·N, 3, 3)
        let translation = cam.t.reshape((bn, 3))?;
        trace.put("camera_head.pose", || {
            pose_matrices(&rotation, &translation)?.reshape((b, n, 4, 4))
        })?;

        let mut out = Outputs::new();
        // Point maps: xy (ray slope) and z before activation, as (B·N, H, W, ·).
        let (xy, z_raw, conf) = match &self.heads {
            PointHeads::Linear { point, conf } => {
                let raw = point.forward(&point_tokens, h, w)?;
                trace.put("point_head.raw", || raw.reshape((b, n, hh, ww, 3)))?;
                let conf = conf.forward(&conf_tokens, h, w)?;
                (
                    raw.narrow(D::Minus1, 0, 2)?,
                    raw.narrow(D::Minus1, 2, 1)?,
                    conf,
                )
            }
            PointHeads::Conv { point, conf } => {
                let outs =
                    point.forward(&point_tokens, h, w, (hh, ww), (b, n), "point_head", trace)?;
                trace.put("point_head.xy_raw", || outs[0].reshape((b, n, 2, hh, ww)))?;
                trace.put("point_head.z_raw", || outs[1].reshape((b, n, 1, hh, ww)))?;
                let conf = conf.forward(
                    &conf_tokens,
                    h,
                    w,
                    (hh, ww),
                    (b, n),
                    "conf_head",
                    &mut Trace::off(),
                )?;
                let xy = outs[0].permute((0, 2, 3, 1))?;
                let z = outs[1].permute((0, 2, 3, 1))?;
                (xy, z, conf[0].permute((0, 2, 3, 1))?.contiguous()?)
            }
        };
        let (xy, z) = match self.variant {
            Variant::Pi3 => (xy, z_raw.exp()?),
            Variant::Pi3x => (xy, z_raw.clamp(f32::MIN, 15f32)?.exp()?),
            Variant::Geoff3d => {
                // nan_to_num, then the clamps of the reference.
                let xy = nan_to_zero(&xy)?.clamp(-1e4f32, 1e4f32)?;
                (xy, nan_to_zero(&z_raw)?.clamp(-15f32, 15f32)?.exp()?)
            }
        };
        let local = Tensor::cat(&[xy.broadcast_mul(&z)?, z.clone()], D::Minus1)?; // (BN, H, W, 3)
        if self.variant != Variant::Pi3 {
            let ones = Tensor::ones((bn, hh, ww, 1), DType::F32, &self.device)?;
            let r = Tensor::cat(&[xy.clone(), ones], D::Minus1)?;
            let norm = r
                .sqr()?
                .sum_keepdim(D::Minus1)?
                .sqrt()?
                .clamp(1e-12f32, f32::MAX)?;
            out.insert(
                "rays".into(),
                r.broadcast_div(&norm)?.reshape((b, n, hh, ww, 3))?,
            );
        }
        // World points: R·local + t per view.
        let local_flat = local.reshape((bn, hh * ww, 3))?;
        let world = local_flat
            .matmul(&rotation.transpose(1, 2)?.contiguous()?)?
            .broadcast_add(&translation.unsqueeze(1)?)?;
        let per_view_scalar = |vals: &[f64]| -> candle_core::Result<Tensor> {
            let v: Vec<f32> = (0..bn).map(|k| vals[k / n] as f32).collect();
            Tensor::from_vec(v, (bn, 1, 1), &self.device)
        };
        let (points, local_out, final_translation) = match self.variant {
            Variant::Pi3 => (world, local_flat, translation),
            Variant::Pi3x => {
                let md = self
                    .metric_decoder
                    .as_ref()
                    .ok_or_else(|| missing("metric_decoder"))?;
                let mh = self
                    .metric_head
                    .as_ref()
                    .ok_or_else(|| missing("metric_head"))?;
                let token = self
                    .metric_token
                    .as_ref()
                    .ok_or_else(|| missing("metric_token"))?;
                let ctx = concat.reshape((b, n * t, 2 * dim))?;
                let query = token.broadcast_as((b, 1, md.cfg.in_dim))?;
                let mhd = md.cfg.dim / md.cfg.num_heads;
                let q_rope = Rope2d::new(
                    self.cfg.decoder.rope_freq,
                    mhd,
                    &Positions {
                        rows: vec![0.0],
                        cols: vec![0.0],
                    },
                    &self.device,
                )?;
                let k_rope = Rope2d::new(
                    self.cfg.decoder.rope_freq,
                    mhd,
                    &pos.repeat(n),
                    &self.device,
                )?;
                let mo = md.forward(&query, &ctx, &q_rope, &k_rope)?;
                trace.put("metric_decoder.out", || Ok(mo.clone()))?;
                let raw = mh.forward(&mo)?;
                trace.put("metric_head.raw", || Ok(raw.clone()))?;
                let metric = raw.exp()?.reshape(b)?;
                out.insert("metric".into(), metric.clone());
                // The scale of each sample, repeated per view: (B·N, 1, 1).
                let s = metric
                    .reshape((b, 1, 1, 1))?
                    .broadcast_as((b, n, 1, 1))?
                    .reshape((bn, 1, 1))?;
                (
                    world.broadcast_mul(&s)?,
                    local_flat.broadcast_mul(&s)?,
                    translation.broadcast_mul(&s.reshape((bn, 1))?)?,
                )
            }
            Variant::Geoff3d => {
                let s = per_view_scalar(&world_scale)?;
                let centre: Vec<f32> = (0..bn)
                    .flat_map(|k| {
                        world_centre[k / n]
                            .iter()
                            .map(|&c| c as f32)
                            .collect::<Vec<_>>()
                    })
                    .collect();
                let c = Tensor::from_vec(centre, (bn, 1, 3), &self.device)?;
                out.insert("metric".into(), Tensor::ones(b, DType::F32, &self.device)?);
                let cv: Vec<f32> = world_centre
                    .iter()
                    .flat_map(|c| c.iter().map(|&v| v as f32).collect::<Vec<_>>())
                    .collect();
                out.insert(
                    "world_translation_center".into(),
                    Tensor::from_vec(cv, (b, 1, 3), &self.device)?,
                );
                let sv: Vec<f32> = world_scale.iter().map(|&s| s as f32).collect();
                out.insert(
                    "world_translation_scale".into(),
                    Tensor::from_vec(sv, (b, 1, 1), &self.device)?,
                );
                let moved = translation
                    .broadcast_mul(&s.reshape((bn, 1))?)?
                    .broadcast_add(&c.reshape((bn, 3))?)?;
                (
                    world.broadcast_mul(&s)?.broadcast_add(&c)?,
                    local_flat.broadcast_mul(&s)?,
                    moved,
                )
            }
        };
        out.insert("points".into(), points.reshape((b, n, hh, ww, 3))?);
        out.insert("local_points".into(), local_out.reshape((b, n, hh, ww, 3))?);
        out.insert("conf".into(), conf.reshape((b, n, hh, ww, 1))?);
        out.insert(
            "camera_poses".into(),
            pose_matrices(&rotation, &final_translation)?.reshape((b, n, 4, 4))?,
        );
        Ok(out)
    }

    /// Pi3X pose injection after decoder block `i` (the `k`-th injection): runs on the patch
    /// tokens of the posed views only (identical to the reference's masked attention, whose
    /// output on unposed views is multiplied by 0) and adds the result.
    fn inject_poses(
        &self,
        k: usize,
        x: &Tensor,
        poses: &[crate::priors::Pi3xPoses],
        (h, w): (usize, usize),
        trace: &mut Trace,
    ) -> Result<Tensor> {
        let (b, n, t, dim) = x.dims4()?;
        let hw = h * w;
        let nreg = t - hw;
        let blk = &self.pose_inject[k];
        let zeros = Tensor::zeros((hw, dim), DType::F32, &self.device)?;
        let mut per_b = Vec::with_capacity(b);
        for (bi, pp) in poses.iter().enumerate() {
            let posed: Vec<usize> = (0..n).filter(|&v| pp.mask[v]).collect();
            let mut views = vec![zeros.clone(); n];
            if !posed.is_empty() {
                let idx = Tensor::from_vec(
                    posed.iter().map(|&v| v as u32).collect::<Vec<_>>(),
                    posed.len(),
                    &self.device,
                )?;
                let tokens = x
                    .get(bi)?
                    .index_select(&idx, 0)?
                    .narrow(1, nreg, hw)?
                    .contiguous()?
                    .reshape((1, posed.len() * hw, dim))?;
                let viewmats: Vec<Matrix4<f64>> = posed
                    .iter()
                    .map(|&v| {
                        pp.normalized[v]
                            .try_inverse()
                            .unwrap_or_else(Matrix4::identity)
                    })
                    .collect();
                let o = blk
                    .forward(&tokens, &viewmats, h, w)?
                    .reshape((posed.len(), hw, dim))?;
                for (j, &v) in posed.iter().enumerate() {
                    views[v] = o.get(j)?;
                }
            }
            per_b.push(Tensor::stack(&views, 0)?);
        }
        let delta = Tensor::stack(&per_b, 0)?; // (B, N, hw, C), zero on unposed views
        trace.put(format!("pose_inject_{k}.out"), || Ok(delta.clone()))?;
        let patches = (x.narrow(2, nreg, hw)? + delta)?;
        Ok(Tensor::cat(&[x.narrow(2, 0, nreg)?, patches], 2)?)
    }
}

/// Camera-to-world matrices (P, 4, 4) from rotations (P, 3, 3) and translations (P, 3).
fn pose_matrices(rotation: &Tensor, translation: &Tensor) -> candle_core::Result<Tensor> {
    let p = rotation.dim(0)?;
    let top = Tensor::cat(&[rotation, &translation.unsqueeze(2)?], 2)?;
    let bottom = Tensor::new(&[0f32, 0.0, 0.0, 1.0], rotation.device())?
        .reshape((1, 1, 4))?
        .broadcast_as((p, 1, 4))?;
    Tensor::cat(&[&top, &bottom.contiguous()?], 1)
}

/// NaN → 0 (the reference's `nan_to_num` before its clamps; ±inf are clamped afterwards).
fn nan_to_zero(x: &Tensor) -> Result<Tensor> {
    let is_num = x.eq(x)?;
    Ok(is_num.where_cond(x, &x.zeros_like()?)?)
}
