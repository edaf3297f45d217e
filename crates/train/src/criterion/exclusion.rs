//! `ExcludeTopNPercentPixelLoss` with 5 % on real data only (SPEC-TRAIN §5.2, last part): the
//! per-pixel losses of one view become one mean, after each real sample drops its largest 5 %.

use super::inputs::GroundTruth;
use super::ops::masked_mean;
use candle_core::{DType, Result, Tensor};

/// The share of a real sample's valid pixels that is kept, as a fraction num/den.
const KEEP_NUMERATOR: usize = 95;
const KEEP_DENOMINATOR: usize = 100;

/// Mean of the per-pixel losses (B, H, W) of view `v` over the kept pixels: all valid pixels of
/// synthetic samples, the floor(0.95·n) smallest of each real sample's n valid pixels. Which
/// pixels are kept is decided from the values (no gradient flows through the choice).
pub fn mean_without_worst(loss: &Tensor, gt: &GroundTruth, v: usize) -> Result<Tensor> {
    let values: Vec<f32> = loss
        .detach()
        .flatten_all()?
        .to_dtype(DType::F32)?
        .to_vec1()?;
    let px = gt.shape().height * gt.shape().width;
    let mut keep = vec![0f32; values.len()];
    let mut kept = 0;
    for (b, &synthetic) in gt.is_synthetic.iter().enumerate() {
        let offset = b * px;
        let mut valid: Vec<usize> = (0..px).filter(|&i| gt.pixel_mask(b, v)[i]).collect();
        if !synthetic {
            valid.sort_by(|&i, &j| values[offset + i].total_cmp(&values[offset + j]));
            valid.truncate(valid.len() * KEEP_NUMERATOR / KEEP_DENOMINATOR);
        }
        for i in &valid {
            keep[offset + i] = 1.0;
        }
        kept += valid.len();
    }
    let keep = Tensor::from_vec(keep, loss.dims(), loss.device())?;
    masked_mean(loss, &keep, kept)
}
