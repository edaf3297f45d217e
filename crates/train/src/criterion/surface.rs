//! The two surface losses of term A on synthetic samples (SPEC-TRAIN §5.2): normals of the
//! camera-frame point map (MoGe style) and gradient matching of the log depth.

use super::ops::{atan2, cross, dot, norm_last};
use candle_core::{DType, Result, Tensor, D};

/// Angle bounds and the smooth-L1 knee of the normal loss, in radians.
const MIN_ANGLE: f64 = 1.0 * std::f64::consts::PI / 180.0;
const MAX_ANGLE: f64 = 90.0 * std::f64::consts::PI / 180.0;
const BETA: f64 = 3.0 * std::f64::consts::PI / 180.0;

/// Gradient-matching scales (strides 1, 2, 4, 8) and the clamp on each difference.
const GRADIENT_SCALES: usize = 4;
const GRADIENT_CLAMP: f64 = 100.0;

/// Rows `[start, start+len)` and columns `[col, col+cols)` of a (B, H, W, …) tensor.
fn window(t: &Tensor, row: usize, rows: usize, col: usize, cols: usize) -> Result<Tensor> {
    t.narrow(1, row, rows)?.narrow(2, col, cols)
}

/// The normal loss N(pred, gt, mask) of camera-frame point maps (B, H, W, 3) with a 0/1 mask
/// (B, H, W): four triangle normals per 2×2 quad, the angle between predicted and true normal
/// clamped to [1°, 90°] under a smooth L1 with β = 3°, summed over the triangles whose three
/// corners are valid, divided by (quads with any such triangle)·4·max(H, W).
pub fn normal_loss(pred: &Tensor, gt: &Tensor, mask: &Tensor) -> Result<Tensor> {
    let (_, h, w, _) = pred.dims4()?;
    if h < 2 || w < 2 {
        return Tensor::zeros((), DType::F32, pred.device());
    }
    let corners = |t: &Tensor| -> Result<[Tensor; 4]> {
        Ok([
            window(t, 0, h - 1, 0, w - 1)?, // left-up
            window(t, 0, h - 1, 1, w - 1)?, // right-up
            window(t, 1, h - 1, 0, w - 1)?, // left-down
            window(t, 1, h - 1, 1, w - 1)?, // right-down
        ])
    };
    let triangle_normals = |t: &Tensor| -> Result<[Tensor; 4]> {
        let [lu, ru, ld, rd] = corners(t)?;
        Ok([
            cross(&(&ru - &rd)?, &(&ld - &rd)?)?,
            cross(&(&lu - &ru)?, &(&rd - &ru)?)?,
            cross(&(&ld - &lu)?, &(&ru - &lu)?)?,
            cross(&(&rd - &ld)?, &(&lu - &ld)?)?,
        ])
    };
    let [m_lu, m_ru, m_ld, m_rd] = corners(mask)?;
    let triangle_masks = [
        ((&m_ru * &m_ld)? * &m_rd)?,
        ((&m_lu * &m_rd)? * &m_ru)?,
        ((&m_ld * &m_ru)? * &m_lu)?,
        ((&m_rd * &m_lu)? * &m_ld)?,
    ];
    let predicted = triangle_normals(pred)?;
    let expected = triangle_normals(gt)?;
    let mut total: Option<Tensor> = None;
    for k in 0..4 {
        let (a, b) = (&predicted[k], &expected[k]);
        let sine = (norm_last(&cross(a, b)?)?.squeeze(D::Minus1)? + 1e-12)?;
        let angle = atan2(&sine, &dot(a, b)?)?.clamp(MIN_ANGLE, MAX_ANGLE)?;
        let quadratic = (angle.sqr()? * (0.5 / BETA))?;
        let linear = (&angle - BETA / 2.0)?;
        let smooth = angle.lt(BETA)?.where_cond(&quadratic, &linear)?;
        let masked = (smooth * &triangle_masks[k])?.sum_all()?;
        total = Some(match total {
            None => masked,
            Some(t) => (t + masked)?,
        });
    }
    let any: Vec<f32> = triangle_masks[0]
        .maximum(&triangle_masks[1])?
        .maximum(&triangle_masks[2])?
        .maximum(&triangle_masks[3])?
        .flatten_all()?
        .to_vec1()?;
    let quads = any.iter().filter(|&&m| m > 0.0).count();
    let total = total.expect("four triangles");
    if quads == 0 {
        return total.zeros_like();
    }
    total / (quads * 4 * h.max(w)) as f64
}

/// Every `step`-th row and column of a (B, H, W) tensor (`t[:, ::step, ::step]`).
fn subsample(t: &Tensor, step: usize) -> Result<Tensor> {
    if step == 1 {
        return Ok(t.clone());
    }
    let (_, h, w) = t.dims3()?;
    let index = |n: usize| -> Result<Tensor> {
        let idx: Vec<u32> = (0..n).step_by(step).map(|i| i as u32).collect();
        Tensor::from_vec(idx.clone(), idx.len(), t.device())
    };
    t.contiguous()?
        .index_select(&index(h)?, 1)?
        .index_select(&index(w)?, 2)
}

/// Gradient matching GM(pred, gt, mask) of (B, H, W) maps: at strides 1, 2, 4, 8 the absolute
/// differences of the masked residual between neighbours along W and along H (both neighbours
/// valid, each clamped at 100), summed and divided by the scale's valid count; 0 at a scale
/// without valid pixels.
pub fn gradient_matching_loss(pred: &Tensor, gt: &Tensor, mask: &Tensor) -> Result<Tensor> {
    let mut total = Tensor::zeros((), DType::F32, pred.device())?;
    for scale in 0..GRADIENT_SCALES {
        let step = 1 << scale;
        let (p, g, m) = (
            subsample(pred, step)?,
            subsample(gt, step)?,
            subsample(mask, step)?,
        );
        let valid = m.sum_all()?.to_scalar::<f32>()?;
        if valid == 0.0 {
            continue;
        }
        let residual = (&m * (p - g)?)?;
        let (_, h, w) = residual.dims3()?;
        let mut sum = Tensor::zeros((), DType::F32, pred.device())?;
        for (axis, len) in [(2, w), (1, h)] {
            if len < 2 {
                continue;
            }
            let diff = (residual.narrow(axis, 1, len - 1)? - residual.narrow(axis, 0, len - 1)?)?;
            let pair_mask = (m.narrow(axis, 1, len - 1)? * m.narrow(axis, 0, len - 1)?)?;
            let g = (diff.abs()? * pair_mask)?.minimum(GRADIENT_CLAMP)?;
            sum = (sum + g.sum_all()?)?;
        }
        total = (total + (sum / valid as f64)?)?;
    }
    Ok(total)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn identical_maps_give_the_floor_angle_and_zero_gradient_loss() {
        // Equal normals: the angle is clamped up to 1°, below β: 0.5·(1°)²/3° per triangle.
        let pts: Vec<f32> = (0..3 * 4)
            .flat_map(|i| {
                let (y, x) = ((i / 4) as f32, (i % 4) as f32);
                [x, y, 10.0 + 0.1 * x * y]
            })
            .collect();
        let p = Tensor::from_vec(pts, (1, 3, 4, 3), &Device::Cpu).unwrap();
        let mask = Tensor::ones((1, 3, 4), DType::F32, &Device::Cpu).unwrap();
        let n: f32 = normal_loss(&p, &p, &mask).unwrap().to_scalar().unwrap();
        let per_triangle = 0.5 * MIN_ANGLE * MIN_ANGLE / BETA;
        let want = per_triangle * 4.0 * 6.0 / (6.0 * 4.0 * 4.0);
        assert!((n as f64 - want).abs() < 1e-7, "{n} vs {want}");
        let z = p.narrow(3, 2, 1).unwrap().squeeze(3).unwrap();
        let gm: f32 = gradient_matching_loss(&z, &z, &mask)
            .unwrap()
            .to_scalar()
            .unwrap();
        assert_eq!(gm, 0.0);
    }
}
