//! The simulated predictor: returns a scene's ground truth for a chunk with seeded errors that
//! mimic a bounded-view feed-forward model (SPEC-SYNTH "Simulated predictor"). It is a
//! simulation for studying SLRF, not a model; outputs are labelled `simulated:<profile>`.
//!
//! Error model, in the metric scene frame, for a chunk with camera centroid c, main horizontal
//! axis a and half-extent E (largest |(C − c)·a| over its cameras); for a view at s = (C − c)·a/E:
//! 1. deformation: C += g·s·(C − c) + b·E·s²·z (scale drift g, bow b), the camera tilts with
//!    the bow's slope and its depth scales by 1 + g·s;
//! 2. chunk similarity about c: scale 1 + σ_s·N, yaw, roll/pitch, translation;
//! 3. per-view noise on centre and rotation;
//! 4. per-view relative depth error: bias + smooth warp + pixel noise + outliers at depth edges;
//!    a depth prior pulls bias and warp towards the prior's own error;
//! 5. normalisation (SPEC-SLRF §5) and, for the arbitrary frame, a random similarity.
//!
//! Every draw comes from `rng_for(seed, Stage::Predictor, k)` with k derived from the chunk
//! (id and view names) and, per view, its scene index: a view predicted in two chunks gets
//! two different errors (what makes seams), and results never depend on thread order.

use crate::error::SynthError;
use crate::profile::Profile;
use geoff3d_core::predictor::{
    Capabilities, ChunkInput, ChunkPrediction, ChunkView, Map2, OutputFrame, PredictError,
    Predictor, ViewPrediction,
};
use geoff3d_core::rng::{normal, rng_for, splitmix64, Rng, Stage};
use geoff3d_core::rotation::{exp_so3, rot_x, rot_y, rot_z};
use geoff3d_core::{Mat3, Pinhole, Se3, Sim3, Vec3};
use geoff3d_io::Scene;
use rand::Rng as _;
use rayon::prelude::*;
use std::collections::HashMap;
use std::path::PathBuf;

/// Ground truth of one view.
#[derive(Clone, Debug)]
struct GtView {
    c2w: Se3,
    /// Intrinsics at the image resolution.
    k: Pinhole,
    depth_path: PathBuf,
}

/// A `Predictor` backed by a scene's ground truth and an error [`Profile`].
pub struct SimulatedPredictor {
    profile: Profile,
    views: HashMap<String, GtView>,
}

/// Per-chunk quantities shared by its views.
struct ChunkModel {
    centroid: Vec3,
    axis: Vec3,
    extent: f64,
    bow: f64,
    drift: f64,
    /// Chunk similarity about the centroid (metric).
    scale: f64,
    rot: Mat3,
    trans: Vec3,
    /// Output frame similarity applied after normalisation (identity for the world frame).
    frame: Sim3,
}

impl SimulatedPredictor {
    /// Build from a loaded scene whose used views all have ground-truth cameras, intrinsics
    /// and depth; refuses the scene otherwise, naming the first view that lacks them.
    pub fn new(scene: &Scene, profile: Profile) -> Result<Self, SynthError> {
        let mut views = HashMap::new();
        for (_, v) in scene.used_views() {
            let missing = |what: &str| SynthError::MissingGroundTruth {
                name: v.name.clone(),
                message: format!("no {what}"),
            };
            let c2w = v
                .gt_c2w
                .ok_or_else(|| missing("ground-truth camera (cams/<stem>.txt)"))?;
            let mut k = v.intrinsics.ok_or_else(|| missing("intrinsics"))?;
            let depth_path = v
                .depth_path
                .clone()
                .ok_or_else(|| missing("ground-truth depth (depth/<stem>.npy|exr)"))?;
            if v.width > 0 && v.height > 0 {
                if k.width == 0 || k.height == 0 {
                    k.width = v.width;
                    k.height = v.height;
                } else if (k.width, k.height) != (v.width, v.height) {
                    k = k.resized(v.width, v.height);
                }
            }
            if !k.is_valid() {
                return Err(missing("valid intrinsics with an image size"));
            }
            views.insert(v.name.clone(), GtView { c2w, k, depth_path });
        }
        if views.is_empty() {
            return Err(SynthError::MissingGroundTruth {
                name: scene.root.display().to_string(),
                message: "the scene has no used views".into(),
            });
        }
        Ok(SimulatedPredictor { profile, views })
    }

    pub fn profile(&self) -> &Profile {
        &self.profile
    }
}

/// FNV-1a of the chunk's view names in input order.
fn names_hash(views: &[ChunkView]) -> u64 {
    geoff3d_core::hash::fnv1a64(
        views
            .iter()
            .flat_map(|v| v.name.bytes().chain(std::iter::once(0))),
    )
}

fn normal3(r: &mut Rng) -> Vec3 {
    Vec3::new(normal(r), normal(r), normal(r))
}

/// Uniformly random rotation (Shoemake's quaternion method).
fn random_rotation(r: &mut Rng) -> Mat3 {
    let (u1, u2, u3): (f64, f64, f64) = (r.gen(), r.gen(), r.gen());
    let tau = std::f64::consts::TAU;
    let q = nalgebra::Quaternion::new(
        (u1).sqrt() * (tau * u3).cos(),
        (1.0 - u1).sqrt() * (tau * u2).sin(),
        (1.0 - u1).sqrt() * (tau * u2).cos(),
        (u1).sqrt() * (tau * u3).sin(),
    );
    nalgebra::UnitQuaternion::from_quaternion(q)
        .to_rotation_matrix()
        .into_inner()
}

/// Main horizontal direction of the camera centres (top eigenvector of the XY covariance).
fn main_axis(centres: &[Vec3], c: &Vec3) -> Vec3 {
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in centres {
        let (dx, dy) = (p.x - c.x, p.y - c.y);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    let theta = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    Vec3::new(theta.cos(), theta.sin(), 0.0)
}

/// Pixels of a depth map whose 4-neighbourhood jumps by more than `threshold` (relative) or
/// touches the sky.
fn depth_edges(d: &Map2, threshold: f32) -> Vec<bool> {
    let (w, h) = (d.width as usize, d.height as usize);
    let mut out = vec![false; w * h];
    for v in 0..h {
        for u in 0..w {
            let z = d.data[v * w + u];
            if z <= 0.0 {
                continue;
            }
            let mut edge = false;
            for (du, dv) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                let (nu, nv) = (u as i64 + du, v as i64 + dv);
                if nu < 0 || nv < 0 || nu >= w as i64 || nv >= h as i64 {
                    continue;
                }
                let n = d.data[nv as usize * w + nu as usize];
                if n <= 0.0 || (n - z).abs() > threshold * z {
                    edge = true;
                    break;
                }
            }
            out[v * w + u] = edge;
        }
    }
    out
}

/// Smooth relative warp over the image: three random low-frequency cosines (at most one cycle
/// per image), scaled to RMS `sigma`.
struct Warp {
    terms: [(f64, f64, f64, f64); 3],
    norm: f64,
}

impl Warp {
    fn draw(r: &mut Rng, sigma: f64) -> Warp {
        let mut terms = [(0.0, 0.0, 0.0, 0.0); 3];
        let mut sq = 0.0;
        for t in &mut terms {
            let amp = normal(r);
            let fx: f64 = r.gen_range(-1.0..1.0);
            let fy: f64 = r.gen_range(-1.0..1.0);
            let phase: f64 = r.gen_range(0.0..std::f64::consts::TAU);
            sq += amp * amp;
            *t = (amp, fx, fy, phase);
        }
        let norm = if sq > 0.0 {
            sigma / (0.5 * sq).sqrt()
        } else {
            0.0
        };
        Warp { terms, norm }
    }

    fn at(&self, x: f64, y: f64) -> f64 {
        if self.norm == 0.0 {
            return 0.0;
        }
        let tau = std::f64::consts::TAU;
        self.norm
            * self
                .terms
                .iter()
                .map(|(a, fx, fy, ph)| a * (tau * (fx * x + fy * y) + ph).cos())
                .sum::<f64>()
    }
}

impl SimulatedPredictor {
    fn chunk_model(&self, input: &ChunkInput, gts: &[&GtView], key: u64) -> ChunkModel {
        let p = &self.profile;
        let mut r = rng_for(input.seed, Stage::Predictor, key);
        let centres: Vec<Vec3> = gts.iter().map(|g| g.c2w.t).collect();
        let centroid = centres.iter().sum::<Vec3>() / centres.len() as f64;
        let axis = main_axis(&centres, &centroid);
        let extent = centres
            .iter()
            .map(|c| (c - centroid).dot(&axis).abs())
            .fold(0.0, f64::max);
        let bow = p.deformation.bow_sigma * normal(&mut r);
        let drift = p.deformation.scale_drift_sigma * normal(&mut r);
        let scale = 1.0 + p.chunk.scale_sigma * normal(&mut r);
        let yaw = p.chunk.yaw_sigma_deg.to_radians() * normal(&mut r);
        let roll = p.chunk.tilt_sigma_deg.to_radians() * normal(&mut r);
        let pitch = p.chunk.tilt_sigma_deg.to_radians() * normal(&mut r);
        let rot = rot_z(yaw) * rot_x(roll) * rot_y(pitch);
        let trans = p.chunk.translation_sigma_m * normal3(&mut r);
        let frame = match OutputFrame::from(p.output_frame) {
            OutputFrame::World => Sim3::identity(),
            OutputFrame::Arbitrary => {
                let ff = &p.free_frame;
                let (lo, hi) = (ff.scale_min.ln(), ff.scale_max.ln());
                let s = if hi > lo {
                    r.gen_range(lo..hi).exp()
                } else {
                    ff.scale_min
                };
                Sim3::new(
                    s,
                    random_rotation(&mut r),
                    ff.translation_sigma * normal3(&mut r),
                )
            }
        };
        ChunkModel {
            centroid,
            axis,
            extent,
            bow,
            drift,
            scale,
            rot,
            trans,
            frame,
        }
    }

    fn predict_view(
        &self,
        input: &ChunkInput,
        view: &ChunkView,
        gt: &GtView,
        m: &ChunkModel,
        key: u64,
    ) -> Result<ViewPrediction, PredictError> {
        let p = &self.profile;
        let bad = |reason: String| PredictError::BadView {
            name: view.name.clone(),
            reason,
        };
        let (w, h) = (view.width, view.height);
        let full = geoff3d_io::depth::read_depth(&gt.depth_path).map_err(|e| bad(e.to_string()))?;
        if (full.width, full.height) != (gt.k.width, gt.k.height) {
            return Err(bad(format!(
                "ground-truth depth is {}×{}, the image is {}×{}",
                full.width, full.height, gt.k.width, gt.k.height
            )));
        }
        let depth_gt = geoff3d_io::depth::resize_nearest(&full, w, h);
        let mut r = rng_for(
            input.seed,
            Stage::Predictor,
            splitmix64(key ^ splitmix64(view.scene_index as u64 + 1)),
        );

        // 1. Deformation at this camera.
        let c = gt.c2w.t;
        let s = if m.extent > 1e-6 {
            (c - m.centroid).dot(&m.axis) / m.extent
        } else {
            0.0
        };
        let c_def = c + m.drift * s * (c - m.centroid) + Vec3::z() * (m.bow * m.extent * s * s);
        let local_scale = 1.0 + m.drift * s;
        let tilt = (2.0 * m.bow * s).atan();
        let r_bow = exp_so3(&(m.axis.cross(&Vec3::z()) * tilt));
        // 2. Chunk similarity about the centroid.
        let c_chunk = m.centroid + m.scale * (m.rot * (c_def - m.centroid)) + m.trans;
        let r_chunk = m.rot * r_bow * gt.c2w.r;
        // 3. Per-view camera noise.
        let c_pred = c_chunk + p.view.centre_sigma_m * normal3(&mut r);
        let r_pred = exp_so3(&(p.view.rotation_sigma_deg.to_radians() * normal3(&mut r))) * r_chunk;
        let k_work = gt.k.resized(w, h);
        let focal = 1.0 + p.view.focal_sigma * normal(&mut r);
        let k_pred = match view.intrinsics {
            Some(k) => k,
            None => Pinhole::new(
                k_work.fx * focal,
                k_work.fy * focal,
                k_work.cx,
                k_work.cy,
                w,
                h,
            ),
        };
        // 4. Relative depth error.
        let bias = p.depth.bias_sigma * normal(&mut r);
        let warp = Warp::draw(&mut r, p.depth.warp_sigma);
        let prior = match &view.depth_prior {
            Some(d) if (d.width, d.height) == (w, h) => Some(d),
            Some(d) => {
                return Err(bad(format!(
                    "depth prior is {}×{}, the working size is {w}×{h}",
                    d.width, d.height
                )))
            }
            None => None,
        };
        // The prior's own relative error against the truth, per pixel and its median.
        let prior_err: Option<(Vec<f64>, f64)> = prior.map(|d| {
            let errs: Vec<f64> = d
                .data
                .iter()
                .zip(&depth_gt.data)
                .map(|(&pr, &g)| {
                    if pr > 0.0 && g > 0.0 {
                        pr as f64 * input.scale / g as f64 - 1.0
                    } else {
                        f64::NAN
                    }
                })
                .collect();
            let med = geoff3d_core::stats::median(&errs).unwrap_or(0.0);
            (errs, med)
        });
        let shrink = p.depth_prior.shrink;
        let edges = depth_edges(&depth_gt, p.depth.edge_threshold as f32);
        let depth_scale = m.scale * local_scale;
        let n = (w * h) as usize;
        let mut depth = Map2::zeros(w, h);
        let mut conf = Map2::zeros(w, h);
        let mut points = vec![[0.0f32; 3]; n];
        let inv_scale = 1.0 / input.scale;
        for v in 0..h {
            for u in 0..w {
                let i = (v * w + u) as usize;
                // Draw for every pixel (even sky) so the stream layout is fixed by the size.
                let noise = p.depth.pixel_noise_sigma * normal(&mut r);
                let outlier_draw: f64 = r.gen();
                let outlier_size = normal(&mut r);
                let g = depth_gt.data[i] as f64;
                if g.is_nan() || g <= 0.0 {
                    continue;
                }
                let own = bias + warp.at((u as f64 + 0.5) / w as f64, (v as f64 + 0.5) / h as f64);
                let smooth = match &prior_err {
                    Some((errs, med)) => {
                        let target = if errs[i].is_finite() { errs[i] } else { *med };
                        target + (1.0 - shrink) * (own - target)
                    }
                    None => own,
                };
                let outlier = if edges[i] && outlier_draw < p.depth.edge_outlier_fraction {
                    p.depth.outlier_sigma * outlier_size
                } else {
                    0.0
                };
                let local = noise + outlier;
                let z = g * depth_scale * (1.0 + smooth + local);
                if z.is_nan() || z <= 0.0 {
                    continue;
                }
                let x_world = c_pred + r_pred * k_pred.unproject_pixel(u, v, z);
                let x_norm = m.frame.apply(&((x_world - input.centre) * inv_scale));
                depth.data[i] = (z * inv_scale * m.frame.s) as f32;
                conf.data[i] = (-local.abs() / p.confidence.error_scale).exp() as f32;
                points[i] = [x_norm.x as f32, x_norm.y as f32, x_norm.z as f32];
            }
        }
        let pose_norm = Se3::new(r_pred, (c_pred - input.centre) * inv_scale);
        Ok(ViewPrediction {
            c2w: m.frame.apply_pose(&pose_norm),
            intrinsics: k_pred,
            depth,
            confidence: conf,
            points,
        })
    }
}

impl Predictor for SimulatedPredictor {
    fn name(&self) -> String {
        format!("simulated:{}", self.profile.name)
    }

    fn capabilities(&self) -> Capabilities {
        Capabilities {
            translation_prior: true,
            rotation_prior: true,
            intrinsics_prior: true,
            depth_prior: true,
            output_frame: self.profile.output_frame.into(),
            max_views: self.profile.max_views,
            needs_images: false,
        }
    }

    fn predict(&self, input: &ChunkInput) -> Result<ChunkPrediction, PredictError> {
        if input.views.len() > self.profile.max_views {
            return Err(PredictError::TooManyViews {
                got: input.views.len(),
                max: self.profile.max_views,
            });
        }
        if input.views.is_empty() {
            return Err(PredictError::Failed("empty chunk".into()));
        }
        let latency = self.profile.timing.seconds_per_chunk;
        if latency > 0.0 {
            std::thread::sleep(std::time::Duration::from_secs_f64(latency));
        }
        if !(input.scale.is_finite()
            && input.scale > 0.0
            && input.centre.iter().all(|x| x.is_finite()))
        {
            return Err(PredictError::Failed(format!(
                "invalid normalisation: centre {:?}, scale {}",
                input.centre, input.scale
            )));
        }
        let mut gts = Vec::with_capacity(input.views.len());
        for v in &input.views {
            let gt = self.views.get(&v.name).ok_or_else(|| PredictError::BadView {
                name: v.name.clone(),
                reason: "not a view of the scene the simulated predictor was built from (or it has no ground truth)".into(),
            })?;
            if v.width == 0 || v.height == 0 {
                return Err(PredictError::BadView {
                    name: v.name.clone(),
                    reason: "working size is 0".into(),
                });
            }
            gts.push(gt);
        }
        let key = splitmix64(splitmix64(input.chunk_id as u64) ^ names_hash(&input.views));
        let model = self.chunk_model(input, &gts, key);
        let views = input
            .views
            .par_iter()
            .zip(gts.par_iter())
            .map(|(v, gt)| self.predict_view(input, v, gt, &model, key))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(ChunkPrediction {
            frame: self.profile.output_frame.into(),
            views,
        })
    }
}
