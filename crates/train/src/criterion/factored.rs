//! Term A, `ExcludeTopN(FactoredGeometryRegr3DPlusNormalGMLoss)` (SPEC-TRAIN §5.2): geometry,
//! rays and poses in the view-0 camera frame, each view's loss sets summed.

use super::exclusion::mean_without_worst;
use super::inputs::{GroundTruth, Predictions};
use super::ops::{log1p, log_map, mean_of_concat, robust};
use super::quaternion::{inverse, multiply, rotate, to_rotation};
use super::scale::{average_distance, divide_per_sample, view, views as views_of};
use super::surface::{gradient_matching_loss, normal_loss};
use super::Part;
use candle_core::{Result, Tensor, D};

/// The weight of the normal and of the gradient-matching loss.
const SURFACE_WEIGHT: f64 = 3.0;

/// The loss sets of term A, in the reference's order.
pub const LOSS_SETS: [&str; 8] = [
    "pts3d",
    "cam_pts3d",
    "depth_z",
    "ray_directions",
    "pose_quats",
    "pose_trans",
    "normal",
    "gradient_matching",
];

/// Poses of every view relative to view 0, with translations divided by the scale factor.
struct FramePoses {
    quats: Vec<Tensor>,
    trans: Vec<Tensor>,
}

/// Points (B, H, W, 3) in the camera frame of a pose (R (B, 3, 3), t (B, 3)): Rᵀ(p − t).
fn to_camera_frame(points: &Tensor, r: &Tensor, t: &Tensor) -> Result<Tensor> {
    let (b, h, w, _) = points.dims4()?;
    let flat = points
        .reshape((b, h * w, 3))?
        .broadcast_sub(&t.unsqueeze(1)?)?;
    // Row vectors: (p − t)ᵀ·R = (Rᵀ(p − t))ᵀ.
    flat.matmul(r)?.reshape((b, h, w, 3))
}

/// Poses relative to view 0: q'_i = q_0⁻¹⊗q_i, t'_i = R(q_0⁻¹)(t_i − t_0)/f; view 0 is the
/// identity and the origin.
fn relative_to_first(quats: &Tensor, trans: &Tensor, factor: &Tensor) -> Result<FramePoses> {
    let views = quats.dims()[1];
    let q0_inv = inverse(&view(quats, 0)?)?;
    let r0_inv = to_rotation(&q0_inv)?;
    let t0 = view(trans, 0)?;
    let mut out = FramePoses {
        quats: Vec::with_capacity(views),
        trans: Vec::with_capacity(views),
    };
    for v in 0..views {
        if v == 0 {
            let identity = Tensor::new(&[0f32, 0., 0., 1.], quats.device())?;
            out.quats
                .push(identity.broadcast_as(q0_inv.dims())?.contiguous()?);
            out.trans.push(t0.zeros_like()?);
            continue;
        }
        out.quats.push(multiply(&q0_inv, &view(quats, v)?)?);
        let t = rotate(&r0_inv, &(view(trans, v)? - &t0)?)?;
        out.trans.push(divide_per_sample(&t, factor)?);
    }
    Ok(out)
}

/// The pose of view j relative to view i: (q_i⁻¹⊗q_j, R(q_i⁻¹)(t_j − t_i)).
pub fn pose_between(
    qi: &Tensor,
    ti: &Tensor,
    qj: &Tensor,
    tj: &Tensor,
) -> Result<(Tensor, Tensor)> {
    let qi_inv = inverse(qi)?;
    let q = multiply(&qi_inv, qj)?;
    let t = rotate(&to_rotation(&qi_inv)?, &(tj - ti)?)?;
    Ok((q, t))
}

/// min over the sign of the true quaternion of ρ(q̂ ∓ q): (B, 4) → (B,).
fn robust_unsigned(pred: &Tensor, gt: &Tensor) -> Result<Tensor> {
    robust(&(pred - gt)?)?.minimum(&robust(&(pred + gt)?)?)
}

/// Rows `samples` of a (B, …) tensor.
pub fn rows(t: &Tensor, samples: &[usize]) -> Result<Tensor> {
    let idx: Vec<u32> = samples.iter().map(|&s| s as u32).collect();
    let idx = Tensor::from_vec(idx, samples.len(), t.device())?;
    t.contiguous()?.index_select(&idx, 0)
}

/// Term A's value and its per-(set, view) parts.
pub fn factored_geometry(gt: &GroundTruth, pred: &Predictions) -> Result<(Tensor, Vec<Part>)> {
    let shape = gt.shape();
    let views = shape.views;
    let masks: Vec<Tensor> = views_of(&gt.mask)?;

    // The GT and the prediction in their own view-0 camera frames.
    let gt_pose0 = view(&gt.camera_pose, 0)?;
    let gt_r0 = gt_pose0.narrow(1, 0, 3)?.narrow(2, 0, 3)?;
    let gt_t0 = gt_pose0.narrow(1, 0, 3)?.narrow(2, 3, 1)?.squeeze(2)?;
    let pred_r0 = to_rotation(&view(&pred.cam_quats, 0)?)?;
    let pred_t0 = view(&pred.cam_trans, 0)?;
    let mut gt_points = Vec::with_capacity(views);
    let mut pred_points = Vec::with_capacity(views);
    for v in 0..views {
        gt_points.push(to_camera_frame(&view(&gt.pts3d, v)?, &gt_r0, &gt_t0)?);
        pred_points.push(to_camera_frame(&view(&pred.pts3d, v)?, &pred_r0, &pred_t0)?);
    }
    let gt_factor = average_distance(&gt_points, &masks)?;
    let pred_factor = average_distance(&pred_points, &masks)?;
    let gt_poses = relative_to_first(&gt.quats, &gt.trans, &gt_factor)?;
    let pred_poses = relative_to_first(&pred.cam_quats, &pred.cam_trans, &pred_factor)?;

    let valid_samples: Vec<Vec<usize>> = (0..views).map(|v| gt.samples_with_pixels(v)).collect();
    let synthetic: Vec<f32> = gt
        .is_synthetic
        .iter()
        .map(|&s| if s { 1.0 } else { 0.0 })
        .collect();
    let synthetic = Tensor::from_vec(synthetic, (shape.samples, 1, 1), gt.mask.device())?;

    let mut parts = Vec::new();
    let mut total: Option<Tensor> = None;
    let mut add = |set: &str, v: usize, value: Tensor| -> Result<()> {
        total = Some(match total.take() {
            None => value.clone(),
            Some(t) => (t + &value)?,
        });
        parts.push(Part {
            term: "factored_geometry_excl",
            set: set.to_string(),
            view: v,
            value,
        });
        Ok(())
    };
    for v in 0..views {
        let gt_x = divide_per_sample(&gt_points[v], &gt_factor)?;
        let pred_x = divide_per_sample(&pred_points[v], &pred_factor)?;
        let gt_cam = divide_per_sample(&view(&gt.pts3d_cam, v)?, &gt_factor)?;
        let pred_cam = divide_per_sample(&view(&pred.pts3d_cam, v)?, &pred_factor)?;
        let gt_depth = gt_cam.narrow(D::Minus1, 2, 1)?;
        let pred_depth = pred_cam.narrow(D::Minus1, 2, 1)?;

        let points = robust(&(log_map(&pred_x)? - log_map(&gt_x)?)?)?;
        add("pts3d", v, mean_without_worst(&points, gt, v)?)?;
        let cam = robust(&(log_map(&pred_cam)? - log_map(&gt_cam)?)?)?;
        add("cam_pts3d", v, mean_without_worst(&cam, gt, v)?)?;
        let depth = robust(&(log_map(&pred_depth)? - log_map(&gt_depth)?)?)?;
        add("depth_z", v, mean_without_worst(&depth, gt, v)?)?;
        let rays = robust(&(view(&pred.ray_directions, v)? - view(&gt.ray_directions, v)?)?)?;
        add("ray_directions", v, rays.mean_all()?)?;

        // Poses: absolute (in the view-0 frame) and of every other view relative to this one.
        let mut quat_parts = vec![robust_unsigned(&pred_poses.quats[v], &gt_poses.quats[v])?];
        let mut trans_parts = Vec::new();
        if !valid_samples[v].is_empty() {
            let s = &valid_samples[v];
            let r = (rows(&pred_poses.trans[v], s)? - rows(&gt_poses.trans[v], s)?)?;
            trans_parts.push(robust(&r)?);
        }
        for other in (0..views).filter(|&o| o != v) {
            let (pq, pt) = pose_between(
                &pred_poses.quats[v],
                &pred_poses.trans[v],
                &pred_poses.quats[other],
                &pred_poses.trans[other],
            )?;
            let (gq, gt_t) = pose_between(
                &gt_poses.quats[v],
                &gt_poses.trans[v],
                &gt_poses.quats[other],
                &gt_poses.trans[other],
            )?;
            quat_parts.push(robust_unsigned(&pq, &gq)?);
            let both: Vec<usize> = valid_samples[v]
                .iter()
                .copied()
                .filter(|b| valid_samples[other].contains(b))
                .collect();
            if !both.is_empty() {
                trans_parts.push(robust(&(rows(&pt, &both)? - rows(&gt_t, &both)?)?)?);
            }
        }
        let device = gt.mask.device();
        add("pose_quats", v, mean_of_concat(&quat_parts, device)?)?;
        add("pose_trans", v, mean_of_concat(&trans_parts, device)?)?;

        let surface_mask = masks[v].broadcast_mul(&synthetic)?;
        let normal = (normal_loss(&pred_cam, &gt_cam, &surface_mask)? * SURFACE_WEIGHT)?;
        add("normal", v, normal)?;
        let gm = gradient_matching_loss(
            &log1p(&pred_depth.squeeze(D::Minus1)?)?,
            &log1p(&gt_depth.squeeze(D::Minus1)?)?,
            &surface_mask,
        )?;
        add("gradient_matching", v, (gm * SURFACE_WEIGHT)?)?;
    }
    let total = total.expect("at least one view");
    Ok((total, parts))
}
