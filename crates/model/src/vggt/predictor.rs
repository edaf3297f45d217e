//! VGGT as an SLRF predictor. It receives no priors (as in the paper's "VGGT + SLRF"
//! baseline): its cameras come from the pose encoding (extrinsics, and intrinsics from the
//! fields of view with the principal point at the image centre), its depth and confidence
//! from the depth head, and its points from that depth unprojected through those cameras
//! (what VGGT's authors recommend over the point head, which is therefore not run here). The
//! output frame is the first camera's at an arbitrary scale, which SLRF places by Sim(3).

use crate::error::Result;
use crate::precision::Precision;
use crate::predictor::{chunk_images, predict_error, refused};
use crate::trace::Trace;
use crate::vggt::{Heads, Vggt, VggtConfig};
use candle_core::Device;
use geoff3d_core::predictor::{
    Capabilities, ChunkInput, ChunkPrediction, Map2, OutputFrame, PredictError, Predictor,
    ViewPrediction,
};
use geoff3d_core::{Mat3, Pinhole, Se3, Vec3};
use std::path::Path;

pub struct VggtPredictor {
    net: Vggt,
    max_views: usize,
}

impl VggtPredictor {
    pub fn new(net: Vggt, max_views: usize) -> Self {
        Self { net, max_views }
    }

    fn run(&self, input: &ChunkInput) -> Result<ChunkPrediction> {
        let dev = self.net.device().clone();
        let (imgs, w, h) = chunk_images(&input.views, self.net.patch_size() as u32, &dev)?;
        let out = self
            .net
            .forward(&imgs, Heads { points: false }, &mut Trace::off())?;
        let values =
            |name: &str| -> Result<Vec<f32>> { Ok(out[name].flatten_all()?.to_vec1::<f32>()?) };
        let (depth, conf) = (values("depth")?, values("depth_conf")?);
        let (extrinsic, intrinsic) = (values("extrinsic")?, values("intrinsic")?);
        let npx = (w * h) as usize;
        let mut views = Vec::with_capacity(input.views.len());
        for i in 0..input.views.len() {
            let e = &extrinsic[12 * i..12 * i + 12];
            let k = &intrinsic[9 * i..9 * i + 9];
            // [R | t] maps world to camera; SLRF wants camera to world.
            let r = Mat3::from_fn(|row, col| e[4 * row + col] as f64);
            let t = Vec3::new(e[3] as f64, e[7] as f64, e[11] as f64);
            let c2w = Se3::new(r, t).inverse();
            let intrinsics = Pinhole::new(k[0] as f64, k[4] as f64, k[2] as f64, k[5] as f64, w, h);
            let d = &depth[npx * i..npx * (i + 1)];
            let points = unproject(d, &intrinsics, &c2w);
            views.push(ViewPrediction {
                c2w,
                intrinsics,
                depth: Map2 {
                    width: w,
                    height: h,
                    data: d.to_vec(),
                },
                // The head's confidence is 1 + exp(c); 1 − 1/conf is the logistic of c, the
                // [0, 1) scale of the other networks' confidences.
                confidence: Map2 {
                    width: w,
                    height: h,
                    data: conf[npx * i..npx * (i + 1)]
                        .iter()
                        .map(|&c| 1.0 - 1.0 / c)
                        .collect(),
                },
                points,
            });
        }
        Ok(ChunkPrediction {
            frame: OutputFrame::Arbitrary,
            views,
        })
    }
}

/// World points of a z-depth map, pixel (u, v) at its centre (u + 0.5, v + 0.5).
fn unproject(depth: &[f32], k: &Pinhole, c2w: &Se3) -> Vec<[f32; 3]> {
    let w = k.width as usize;
    depth
        .iter()
        .enumerate()
        .map(|(i, &z)| {
            let (u, v) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            let z = z as f64;
            let cam = Vec3::new((u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z);
            let p = c2w.apply(&cam);
            [p.x as f32, p.y as f32, p.z as f32]
        })
        .collect()
}

impl Predictor for VggtPredictor {
    fn name(&self) -> String {
        "vggt".into()
    }

    fn capabilities(&self) -> Capabilities {
        Capabilities {
            translation_prior: false,
            rotation_prior: false,
            intrinsics_prior: false,
            depth_prior: false,
            output_frame: OutputFrame::Arbitrary,
            max_views: self.max_views,
            needs_images: true,
        }
    }

    fn predict(&self, input: &ChunkInput) -> std::result::Result<ChunkPrediction, PredictError> {
        if let Some(refusal) = refused(input, self.max_views) {
            return Err(refusal);
        }
        self.run(input).map_err(predict_error)
    }
}

/// Load VGGT as a predictor: `config` defaults to the released VGGT-1B's sizes; `device`,
/// `precision` and `max_views` as for [`crate::predictor::load_predictor`].
pub fn load_vggt_predictor(
    weights_path: &Path,
    config: Option<VggtConfig>,
    device: &str,
    precision: Option<Precision>,
    max_views: usize,
) -> Result<Box<dyn Predictor>> {
    let cfg = config.unwrap_or_else(VggtConfig::full_size);
    let device: Device = crate::device::device_from_name(device)?;
    let precision = precision.unwrap_or_else(|| Precision::default_for(&device));
    let file = crate::params::WeightFile::open(weights_path)?;
    let (net, _) = crate::vggt::network::vggt_from_file(&cfg, &file, &device, precision)?;
    Ok(Box::new(VggtPredictor::new(net, max_views)))
}
