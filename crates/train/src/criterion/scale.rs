//! The `avg_dis` normalisation (SPEC-TRAIN §5.1): per sample, the mean distance of the masked
//! points of all views to the origin of their frame. No centring.

use super::ops::norm_last;
use candle_core::{Result, Tensor, D};

/// f_b = Σ_views Σ_px m·‖p‖ / (Σ m + 1e-8), at least 1e-8, for point maps (B, H, W, 3) and masks
/// (B, H, W) given view by view: a (B,) tensor.
pub fn average_distance(points: &[Tensor], masks: &[Tensor]) -> Result<Tensor> {
    let mut distance_sum: Option<Tensor> = None;
    let mut count: Option<Tensor> = None;
    for (p, m) in points.iter().zip(masks) {
        let d = (norm_last(p)?.squeeze(D::Minus1)? * m)?
            .flatten_from(1)?
            .sum(1)?;
        let c = m.flatten_from(1)?.sum(1)?;
        distance_sum = Some(match distance_sum {
            None => d,
            Some(s) => (s + d)?,
        });
        count = Some(match count {
            None => c,
            Some(s) => (s + c)?,
        });
    }
    let (Some(distance_sum), Some(count)) = (distance_sum, count) else {
        candle_core::bail!("average_distance of no views");
    };
    (distance_sum / (count + 1e-8)?)?.maximum(1e-8)
}

/// Divides each sample's tensor (B, …) by its factor (B,).
pub fn divide_per_sample(t: &Tensor, factor: &Tensor) -> Result<Tensor> {
    let mut shape = vec![factor.dims()[0]];
    shape.extend(std::iter::repeat_n(1, t.rank() - 1));
    t.broadcast_div(&factor.reshape(shape)?)
}

/// View `v` of a stacked (B, N, …) tensor: (B, …).
pub fn view(t: &Tensor, v: usize) -> Result<Tensor> {
    t.narrow(1, v, 1)?.squeeze(1)
}

/// Every view of a stacked (B, N, …) tensor.
pub fn views(t: &Tensor) -> Result<Vec<Tensor>> {
    (0..t.dim(1)?).map(|v| view(t, v)).collect()
}
