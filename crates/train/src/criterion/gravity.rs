//! Term D, `GravityAlignmentLoss` with the cosine distance (SPEC-TRAIN §5.5).

use super::factored::rows;
use super::inputs::{GroundTruth, Predictions};
use super::ops::dot;
use super::quaternion::up_in_camera;
use super::scale::view;
use candle_core::{Result, Tensor};

/// Term D, `GravityAlignmentLoss` (cosine): per view, the mean over samples with valid pixels of
/// 1 − clamp(u(q̂)·u(q), −1, 1), u the world up axis seen from the camera; summed over views.
pub fn gravity(gt: &GroundTruth, pred: &Predictions) -> Result<Tensor> {
    let shape = gt.shape();
    let mut total = Tensor::zeros((), candle_core::DType::F32, gt.mask.device())?;
    for v in 0..shape.views {
        let s = gt.samples_with_pixels(v);
        if s.is_empty() {
            continue;
        }
        let up_pred = up_in_camera(&rows(&view(&pred.cam_quats, v)?, &s)?)?;
        let up_gt = up_in_camera(&rows(&view(&gt.quats, v)?, &s)?)?;
        let cosine = dot(&up_pred, &up_gt)?.clamp(-1.0, 1.0)?;
        let loss = ((cosine * -1.0)? + 1.0)?.mean_all()?;
        total = (total + loss)?;
    }
    Ok(total)
}
