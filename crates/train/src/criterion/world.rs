//! The world-frame terms (SPEC-TRAIN §5.3, §5.4): B, the world points, and C, the world poses,
//! both in the augmented dataset frame the priors define.

use super::exclusion::mean_without_worst;
use super::factored::{pose_between, rows};
use super::inputs::{GroundTruth, Predictions};
use super::ops::{mean_of_concat, robust};
use super::quaternion::to_rotation;
use super::scale::{average_distance, divide_per_sample, view, views as views_of};
use super::Part;
use candle_core::{Result, Tensor, D};

/// Translation and rotation weights of the world pose loss.
const TRANSLATION_WEIGHT: f64 = 2.0;
const ROTATION_WEIGHT: f64 = 1.0;

/// Term B, `ExcludeTopN(WorldFramePointsRegr3D)`: ρ(p̂/f̂ − p/f) per pixel, no log. With
/// `detach_geometry` (stage 1) the predicted points are R(q̂)·sg(local) + t̂ and f̂ is detached,
/// so the gradient reaches only the camera poses.
pub fn world_points(
    gt: &GroundTruth,
    pred: &Predictions,
    detach_geometry: bool,
) -> Result<(Tensor, Vec<Part>)> {
    let views = gt.shape().views;
    let masks: Vec<Tensor> = views_of(&gt.mask)?;
    let gt_points: Vec<Tensor> = views_of(&gt.pts3d)?;
    let pred_points: Vec<Tensor> = (0..views)
        .map(|v| {
            if !detach_geometry {
                return view(&pred.pts3d, v);
            }
            let local = view(&pred.pts3d_cam, v)?.detach();
            let (b, h, w, _) = local.dims4()?;
            let r = to_rotation(&view(&pred.cam_quats, v)?)?;
            // Row vectors: pᵀ·Rᵀ = (R·p)ᵀ.
            let rotated = local.reshape((b, h * w, 3))?.matmul(&r.transpose(1, 2)?)?;
            let t = view(&pred.cam_trans, v)?.unsqueeze(1)?;
            rotated.broadcast_add(&t)?.reshape((b, h, w, 3))
        })
        .collect::<Result<_>>()?;
    let gt_factor = average_distance(&gt_points, &masks)?;
    let mut pred_factor = average_distance(&pred_points, &masks)?;
    if detach_geometry {
        pred_factor = pred_factor.detach();
    }
    let mut parts = Vec::with_capacity(views);
    let mut total: Option<Tensor> = None;
    for v in 0..views {
        let r = (divide_per_sample(&pred_points[v], &pred_factor)?
            - divide_per_sample(&gt_points[v], &gt_factor)?)?;
        let value = mean_without_worst(&robust(&r)?, gt, v)?;
        total = Some(match total {
            None => value.clone(),
            Some(t) => (t + &value)?,
        });
        parts.push(Part {
            term: "world_points_excl",
            set: "world_pts3d".to_string(),
            view: v,
            value,
        });
    }
    Ok((total.expect("at least one view"), parts))
}

/// Σ|·| over the last axis.
fn l1(t: &Tensor) -> Result<Tensor> {
    t.abs()?.sum(D::Minus1)
}

/// min(‖q̂ − q‖₁, ‖q̂ + q‖₁).
fn l1_unsigned(pred: &Tensor, gt: &Tensor) -> Result<Tensor> {
    l1(&(pred - gt)?)?.minimum(&l1(&(pred + gt)?)?)
}

/// Term C, `WorldFramePoseLoss` with L1 distances: absolute translations (t/f, weight 2) and
/// rotations (raw quaternions, sign-free) per view, plus every other view's pose relative to
/// each view; a sample counts in a view only with at least one valid pixel there.
pub fn world_pose(gt: &GroundTruth, pred: &Predictions) -> Result<Tensor> {
    let shape = gt.shape();
    let views = shape.views;
    let device = gt.mask.device();
    let masks: Vec<Tensor> = views_of(&gt.mask)?;
    let gt_points: Vec<Tensor> = views_of(&gt.pts3d)?;
    let pred_points: Vec<Tensor> = views_of(&pred.pts3d)?;
    let gt_factor = average_distance(&gt_points, &masks)?;
    let pred_factor = average_distance(&pred_points, &masks)?;
    let gt_trans = divide_per_sample(&gt.trans, &gt_factor)?;
    let pred_trans = divide_per_sample(&pred.cam_trans, &pred_factor)?;
    let valid: Vec<Vec<usize>> = (0..views).map(|v| gt.samples_with_pixels(v)).collect();
    // Pose v of (B, N, …) restricted to samples `s`.
    let pose =
        |quats: &Tensor, trans: &Tensor, v: usize, s: &[usize]| -> Result<(Tensor, Tensor)> {
            Ok((rows(&view(quats, v)?, s)?, rows(&view(trans, v)?, s)?))
        };
    let mut total = Tensor::zeros((), candle_core::DType::F32, device)?;
    for (v, samples) in valid.iter().enumerate() {
        if samples.is_empty() {
            continue;
        }
        let (pq, pt) = pose(&pred.cam_quats, &pred_trans, v, samples)?;
        let (gq, gtt) = pose(&gt.quats, &gt_trans, v, samples)?;
        let absolute_t = (l1(&(&pt - &gtt)?)?.mean_all()? * TRANSLATION_WEIGHT)?;
        let absolute_q = (l1_unsigned(&pq, &gq)?.mean_all()? * ROTATION_WEIGHT)?;
        total = ((total + absolute_t)? + absolute_q)?;
    }
    for reference in 0..views {
        let mut t_parts = Vec::new();
        let mut q_parts = Vec::new();
        for other in (0..views).filter(|&o| o != reference) {
            let both: Vec<usize> = valid[reference]
                .iter()
                .copied()
                .filter(|b| valid[other].contains(b))
                .collect();
            if both.is_empty() {
                continue;
            }
            let (pqr, ptr) = pose(&pred.cam_quats, &pred_trans, reference, &both)?;
            let (pqo, pto) = pose(&pred.cam_quats, &pred_trans, other, &both)?;
            let (gqr, gtr) = pose(&gt.quats, &gt_trans, reference, &both)?;
            let (gqo, gto) = pose(&gt.quats, &gt_trans, other, &both)?;
            let (pq, pt) = pose_between(&pqr, &ptr, &pqo, &pto)?;
            let (gq, gtt) = pose_between(&gqr, &gtr, &gqo, &gto)?;
            t_parts.push(l1(&(pt - gtt)?)?);
            q_parts.push(l1_unsigned(&pq, &gq)?);
        }
        if t_parts.is_empty() {
            continue;
        }
        let relative_t = (mean_of_concat(&t_parts, device)? * TRANSLATION_WEIGHT)?;
        let relative_q = (mean_of_concat(&q_parts, device)? * ROTATION_WEIGHT)?;
        total = ((total + relative_t)? + relative_q)?;
    }
    Ok(total)
}
