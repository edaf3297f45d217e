//! The networks as SLRF predictors. Priors arrive already normalised by SLRF (SPEC-SLRF §5)
//! and images at the working size; outputs go back in the frame of the priors (GeoFF3D) or in
//! the network's own arbitrary frame (Pi3, Pi3X), which SLRF places by Sim(3).

use crate::config::{ModelConfig, Variant};
use crate::error::{ModelError, Result};
use crate::network::{Inputs, Network};
use crate::precision::Precision;
use crate::preprocess::{resize_depth, resize_rgb, rgb_planes};
use crate::runner::load_network_in;
use crate::trace::Trace;
use candle_core::{Device, Tensor};
use geoff3d_core::predictor::{
    Capabilities, ChunkInput, ChunkPrediction, ChunkView, Map2, OutputFrame, PredictError,
    Predictor, ViewPrediction,
};
use geoff3d_core::{Mat3, Mat4, Pinhole, Se3};
use std::path::Path;

/// A loaded network answering SLRF chunks.
pub struct NetworkPredictor {
    net: Network,
    max_views: usize,
}

impl NetworkPredictor {
    pub fn new(net: Network, max_views: usize) -> Self {
        Self { net, max_views }
    }

    fn run(&self, input: &ChunkInput) -> Result<ChunkPrediction> {
        let variant = self.net.variant();
        let caps = self.capabilities();
        let views = &input.views;
        let n = views.len();
        let dev = self.net.device().clone();
        let (imgs, w, h) = chunk_images(views, self.net.cfg.encoder.patch_size as u32, &dev)?;
        let (wu, hu) = (w as usize, h as usize);
        let mut inputs = Inputs::images_only(imgs);

        if caps.intrinsics_prior && views.iter().any(|v| v.intrinsics.is_some()) {
            let fallback = views
                .iter()
                .find_map(|v| v.intrinsics)
                .map(|k| k.resized(w, h));
            let mut ks = Vec::with_capacity(9 * n);
            let mut mask = Vec::with_capacity(n);
            for v in views {
                let k = v
                    .intrinsics
                    .map(|k| k.resized(w, h))
                    .or(fallback)
                    .unwrap_or(Pinhole::from_hfov_deg(60.0, w, h));
                ks.extend(k.k().transpose().iter().map(|&x| x as f32)); // row-major
                mask.push(v.intrinsics.is_some());
            }
            inputs.intrinsics = Some(Tensor::from_vec(ks, (1, n, 3, 3), &dev)?);
            inputs.mask_ray = Some(mask);
        }
        if caps.depth_prior && views.iter().any(|v| v.depth_prior.is_some()) {
            let mut data = Vec::with_capacity(n * wu * hu);
            let mut mask = Vec::with_capacity(n);
            for v in views {
                match &v.depth_prior {
                    Some(d) => {
                        let d = resize_depth(d, w, h);
                        mask.push(d.data.iter().any(|&x| x > 0.0));
                        data.extend(d.data.iter().map(|&x| {
                            if x.is_finite() && x > 0.0 {
                                x
                            } else {
                                0.0
                            }
                        }));
                    }
                    None => {
                        mask.push(false);
                        data.extend(std::iter::repeat_n(0f32, wu * hu));
                    }
                }
            }
            inputs.depths = Some(Tensor::from_vec(data, (1, n, hu, wu), &dev)?);
            inputs.mask_depth = Some(mask);
        }
        let mat3_rows =
            |r: &Mat3| -> Vec<f32> { (0..9).map(|k| r[(k / 3, k % 3)] as f32).collect() };
        match variant {
            Variant::Geoff3d => {
                if views.iter().any(|v| v.translation_prior.is_some()) {
                    let mut t = Vec::with_capacity(3 * n);
                    for v in views {
                        let p = v.translation_prior.unwrap_or_default();
                        t.extend([p.x as f32, p.y as f32, p.z as f32]);
                    }
                    inputs.world_translations = Some(Tensor::from_vec(t, (1, n, 3), &dev)?);
                    inputs.mask_world_translation = Some(
                        views
                            .iter()
                            .map(|v| v.translation_prior.is_some())
                            .collect(),
                    );
                }
                if views.iter().any(|v| v.rotation_prior.is_some()) {
                    let mut r = Vec::with_capacity(9 * n);
                    for v in views {
                        r.extend(mat3_rows(&v.rotation_prior.unwrap_or_else(Mat3::identity)));
                    }
                    inputs.world_rotations = Some(Tensor::from_vec(r, (1, n, 3, 3), &dev)?);
                    inputs.mask_world_rotation =
                        Some(views.iter().map(|v| v.rotation_prior.is_some()).collect());
                }
            }
            Variant::Pi3x => {
                // A pose prior needs both parts; Pi3X also wants a ray prior beside it (zeros are
                // allowed), so give it an unmasked one when none came.
                let posed: Vec<bool> = views
                    .iter()
                    .map(|v| v.translation_prior.is_some() && v.rotation_prior.is_some())
                    .collect();
                if posed.iter().any(|&p| p) {
                    let mut p = Vec::with_capacity(16 * n);
                    for v in views {
                        let pose = Se3::new(
                            v.rotation_prior.unwrap_or_else(Mat3::identity),
                            v.translation_prior.unwrap_or_default(),
                        );
                        let m: Mat4 = pose.to_matrix4();
                        p.extend((0..16).map(|k| m[(k / 4, k % 4)] as f32));
                    }
                    inputs.poses_c2w = Some(Tensor::from_vec(p, (1, n, 4, 4), &dev)?);
                    inputs.mask_pose = Some(posed);
                }
            }
            Variant::Pi3 => {}
        }

        let out = self.net.forward(&inputs, &mut Trace::off())?;
        let points = out["points"].flatten_all()?.to_vec1::<f32>()?;
        let local = out["local_points"].flatten_all()?.to_vec1::<f32>()?;
        let conf = out["conf"].flatten_all()?.to_vec1::<f32>()?;
        let poses = out["camera_poses"].flatten_all()?.to_vec1::<f32>()?;
        let npx = wu * hu;
        let mut preds = Vec::with_capacity(n);
        for (i, v) in views.iter().enumerate() {
            let m = Mat4::from_fn(|r, c| poses[16 * i + 4 * r + c] as f64);
            let loc = &local[3 * npx * i..3 * npx * (i + 1)];
            let depth = Map2 {
                width: w,
                height: h,
                data: loc.chunks(3).map(|p| p[2]).collect(),
            };
            let confidence = Map2 {
                width: w,
                height: h,
                data: conf[npx * i..npx * (i + 1)]
                    .iter()
                    .map(|&l| 1.0 / (1.0 + (-l).exp()))
                    .collect(),
            };
            let intrinsics = match v.intrinsics {
                Some(k) if caps.intrinsics_prior => k.resized(w, h),
                _ => focal_from_local_points(loc, w, h),
            };
            let pts = points[3 * npx * i..3 * npx * (i + 1)]
                .chunks(3)
                .map(|p| [p[0], p[1], p[2]])
                .collect();
            preds.push(ViewPrediction {
                c2w: Se3::from_matrix4(&m),
                intrinsics,
                depth,
                confidence,
                points: pts,
            });
        }
        Ok(ChunkPrediction {
            frame: caps.output_frame,
            views: preds,
        })
    }
}

/// The chunk's images as one (1, N, 3, H, W) tensor in [0, 1] at the views' working size
/// (all the same, multiples of `patch`), with that width and height.
pub(crate) fn chunk_images(
    views: &[ChunkView],
    patch: u32,
    device: &Device,
) -> Result<(Tensor, u32, u32)> {
    let bad = |v: &ChunkView, reason: String| ModelError::Input {
        name: v.name.clone(),
        reason,
    };
    let (w, h) = (views[0].width, views[0].height);
    let mut imgs = Vec::with_capacity(views.len() * 3 * (w * h) as usize);
    for v in views {
        if (v.width, v.height) != (w, h) || w % patch != 0 || h % patch != 0 {
            return Err(bad(
                v,
                format!(
                    "working size {}×{}: every view must be {w}×{h}, multiples of {patch}",
                    v.width, v.height
                ),
            ));
        }
        let img = v.image.as_ref().ok_or_else(|| bad(v, "no image".into()))?;
        imgs.extend(rgb_planes(&resize_rgb(img, w, h)?));
    }
    let shape = (1, views.len(), 3, h as usize, w as usize);
    Ok((Tensor::from_vec(imgs, shape, device)?, w, h))
}

/// The answer to a chunk request that cannot be run, or `None`: no views, or more than the
/// run's bound.
pub(crate) fn refused(input: &ChunkInput, max_views: usize) -> Option<PredictError> {
    if input.views.is_empty() {
        return Some(PredictError::Failed("empty chunk".into()));
    }
    if input.views.len() > max_views {
        return Some(PredictError::TooManyViews {
            got: input.views.len(),
            max: max_views,
        });
    }
    None
}

/// A model error as the predictor interface reports it: bad input names its view.
pub(crate) fn predict_error(e: ModelError) -> PredictError {
    match e {
        ModelError::Input { name, reason } => PredictError::BadView { name, reason },
        other => PredictError::Failed(other.to_string()),
    }
}

/// Intrinsics recovered from camera-frame points: principal point at the image centre, focal
/// lengths by least squares on x/z = (u + 0.5 − cx)/fx (and likewise y).
pub fn focal_from_local_points(local: &[f32], width: u32, height: u32) -> Pinhole {
    let (cx, cy) = (width as f64 / 2.0, height as f64 / 2.0);
    let (mut sxx, mut sxu, mut syy, mut syv) = (0.0, 0.0, 0.0, 0.0);
    for (i, p) in local.chunks(3).enumerate() {
        let z = p[2] as f64;
        if !z.is_finite() || z <= 0.0 {
            continue;
        }
        let (a, b) = (p[0] as f64 / z, p[1] as f64 / z);
        let u = (i % width as usize) as f64 + 0.5 - cx;
        let v = (i / width as usize) as f64 + 0.5 - cy;
        sxx += a * a;
        sxu += a * u;
        syy += b * b;
        syv += b * v;
    }
    let fallback = Pinhole::from_hfov_deg(60.0, width, height).fx;
    let fx = if sxx > 0.0 && sxu > 0.0 {
        sxu / sxx
    } else {
        fallback
    };
    let fy = if syy > 0.0 && syv > 0.0 {
        syv / syy
    } else {
        fx
    };
    Pinhole::new(fx, fy, cx, cy, width, height)
}

impl Predictor for NetworkPredictor {
    fn name(&self) -> String {
        self.net.variant().name().to_string()
    }

    fn capabilities(&self) -> Capabilities {
        let max_views = self.max_views;
        match self.net.variant() {
            Variant::Geoff3d => Capabilities {
                translation_prior: true,
                rotation_prior: true,
                intrinsics_prior: true,
                depth_prior: true,
                output_frame: OutputFrame::World,
                max_views,
                needs_images: true,
            },
            // Pose priors (translation + rotation together) steer Pi3X, but its output frame
            // is its own (first camera, metric scale): SLRF still aligns it.
            Variant::Pi3x => Capabilities {
                translation_prior: true,
                rotation_prior: true,
                intrinsics_prior: true,
                depth_prior: true,
                output_frame: OutputFrame::Arbitrary,
                max_views,
                needs_images: true,
            },
            Variant::Pi3 => Capabilities {
                translation_prior: false,
                rotation_prior: false,
                intrinsics_prior: false,
                depth_prior: false,
                output_frame: OutputFrame::Arbitrary,
                max_views,
                needs_images: true,
            },
        }
    }

    fn predict(&self, input: &ChunkInput) -> std::result::Result<ChunkPrediction, PredictError> {
        if let Some(refusal) = refused(input, self.max_views) {
            return Err(refusal);
        }
        self.run(input).map_err(predict_error)
    }
}

/// Load a predictor: `config` defaults to the full preset of `variant`; `device` is `cpu` or
/// `cuda` (with the `cuda` feature); `precision` defaults to the device's
/// ([`Precision::default_for`]: f32 on the CPU, bf16 on CUDA). `max_views` is the run's chunk
/// bound M: the networks take any number of views, and a larger chunk than the run planned
/// is a mistake to report, not to run (its memory grows with the views).
pub fn load_predictor(
    variant: Variant,
    weights_path: &Path,
    config: Option<ModelConfig>,
    device: &str,
    precision: Option<Precision>,
    max_views: usize,
) -> Result<Box<dyn Predictor>> {
    let cfg = match config {
        Some(c) => c,
        None => ModelConfig::preset(variant.name())
            .ok_or_else(|| ModelError::UnknownPreset(variant.name().into()))?,
    };
    if cfg.variant() != variant {
        return Err(ModelError::Config {
            path: weights_path.to_path_buf(),
            reason: format!(
                "config '{}' is a {} network, not {}",
                cfg.model,
                cfg.variant().name(),
                variant.name()
            ),
        });
    }
    let device: Device = crate::device::device_from_name(device)?;
    let precision = precision.unwrap_or_else(|| Precision::default_for(&device));
    let (net, _) = load_network_in(&cfg, weights_path, &device, precision)?;
    Ok(Box::new(NetworkPredictor::new(net, max_views)))
}
