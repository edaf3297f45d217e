//! Separable resampling as matrix products, for the paths that need a gradient: an image or
//! grid (…, h, w) resized to (…, H, W) is A_h·x·A_wᵀ with one interpolation matrix per axis.
//! Inference keeps the bilinear kernel ([`crate::bilinear_cpu`], candle's off the CPU) and the
//! host-side bicubic of [`crate::posembed`];
//! neither has a backward pass.

use crate::error::Result;
use candle_core::{Device, Tensor};

/// A dense (n_out, n_in) matrix from per-output (first input, weights) rows.
fn matrix(rows: &[(usize, Vec<f64>)], n_in: usize, device: &Device) -> Result<Tensor> {
    let mut m = vec![0f32; rows.len() * n_in];
    for (i, (lo, ws)) in rows.iter().enumerate() {
        for (k, &w) in ws.iter().enumerate() {
            m[i * n_in + lo + k] += w as f32;
        }
    }
    Ok(Tensor::from_vec(m, (rows.len(), n_in), device)?)
}

/// PyTorch's bilinear weights with `align_corners=False`: the source coordinate of output i is
/// (i + 0.5)·n_in/n_out − 0.5, clamped at 0, shared between its two neighbours.
pub fn bilinear_weights(n_in: usize, n_out: usize) -> Vec<(usize, Vec<f64>)> {
    let scale = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|i| {
            let src = ((i as f64 + 0.5) * scale - 0.5).max(0.0);
            let i0 = (src.floor() as usize).min(n_in - 1);
            let frac = src - i0 as f64;
            if i0 + 1 < n_in {
                (i0, vec![1.0 - frac, frac])
            } else {
                (i0, vec![1.0])
            }
        })
        .collect()
}

/// Resizes the last two axes of `x` (…, h, w) to (…, out_h, out_w) with per-axis weights.
pub fn resize_last_two(
    x: &Tensor,
    rows_h: &[(usize, Vec<f64>)],
    rows_w: &[(usize, Vec<f64>)],
) -> Result<Tensor> {
    let rank = x.rank();
    let (h, w) = (x.dim(rank - 2)?, x.dim(rank - 1)?);
    let a_h = matrix(rows_h, h, x.device())?;
    let a_w_t = matrix(rows_w, w, x.device())?.t()?.contiguous()?;
    let across = x.contiguous()?.broadcast_matmul(&a_w_t)?;
    Ok(a_h.broadcast_matmul(&across)?)
}

/// Bilinear resize (B, C, h, w) → (B, C, out_h, out_w), `align_corners=False`: candle's kernel
/// for inference, the matrix form when a gradient is needed.
pub fn upsample_bilinear(x: &Tensor, out_h: usize, out_w: usize) -> Result<Tensor> {
    if !x.track_op() {
        return Ok(crate::bilinear_cpu::resize_bilinear(
            x, out_h, out_w, false,
        )?);
    }
    let (_, _, h, w) = x.dims4()?;
    resize_last_two(x, &bilinear_weights(h, out_h), &bilinear_weights(w, out_w))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matrix_form_matches_the_bilinear_kernel() {
        let x: Vec<f32> = (0..2 * 3 * 5 * 7)
            .map(|i| ((i * 37) % 11) as f32 * 0.3)
            .collect();
        let x = Tensor::from_vec(x, (2, 3, 5, 7), &Device::Cpu).unwrap();
        for (oh, ow) in [(10, 14), (20, 9), (5, 7), (3, 4)] {
            let want = x.upsample_bilinear2d(oh, ow, false).unwrap();
            let got =
                resize_last_two(&x, &bilinear_weights(5, oh), &bilinear_weights(7, ow)).unwrap();
            let d = crate::compare::max_abs(&(want - got).unwrap()).unwrap();
            assert!(d < 1e-5, "{oh}×{ow}: {d}");
        }
    }
}
