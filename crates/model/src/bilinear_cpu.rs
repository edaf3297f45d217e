//! Bilinear resizing of (B, C, h, w) CPU f32 tensors, `align_corners` either way, with the
//! planes spread over rayon's threads. candle's CPU kernel visits every output element on one
//! thread in f64; at the DPT and conv heads' full-resolution resizes that was a visible part of
//! a forward. Here the per-axis neighbours and weights are computed once (in f64, as candle
//! and PyTorch place the source coordinates) and each output is two f32 blends, as PyTorch
//! computes it for f32 tensors. Each plane is one task, so the thread count does not change
//! a value.

use crate::cpu_map::contiguous_f32;
use candle_core::{CpuStorage, CustomOp1, Layout, Shape};
use rayon::prelude::*;

/// Resize to (out_h, out_w) as `torch.nn.functional.interpolate(mode='bilinear')`.
pub struct Bilinear {
    pub out_h: usize,
    pub out_w: usize,
    pub align_corners: bool,
}

/// For each output index: its two source indices and the weight of the second.
fn taps(n_in: usize, n_out: usize, align_corners: bool) -> Vec<(usize, usize, f32)> {
    let scale = if align_corners {
        if n_out > 1 {
            (n_in - 1) as f64 / (n_out - 1) as f64
        } else {
            0.0
        }
    } else {
        n_in as f64 / n_out as f64
    };
    (0..n_out)
        .map(|i| {
            let src = if align_corners {
                scale * i as f64
            } else {
                (scale * (i as f64 + 0.5) - 0.5).max(0.0)
            };
            let i0 = (src.floor() as usize).min(n_in - 1);
            let i1 = (i0 + 1).min(n_in - 1);
            (i0, i1, (src - i0 as f64).clamp(0.0, 1.0) as f32)
        })
        .collect()
}

impl CustomOp1 for Bilinear {
    fn name(&self) -> &'static str {
        "bilinear"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let &[b, c, h, w] = l.shape().dims() else {
            candle_core::bail!("bilinear: input must be (B, C, H, W), got {:?}", l.shape());
        };
        let (oh, ow) = (self.out_h, self.out_w);
        if h == 0 || w == 0 || oh == 0 || ow == 0 {
            candle_core::bail!("bilinear: {h}×{w} → {oh}×{ow}: empty");
        }
        let x = contiguous_f32(s, l, "bilinear", "input")?;
        let rows = taps(h, oh, self.align_corners);
        let cols = taps(w, ow, self.align_corners);
        let mut out = vec![0f32; b * c * oh * ow];
        out.par_chunks_exact_mut(oh * ow)
            .zip(x.par_chunks_exact(h * w))
            .for_each(|(dst, src)| {
                for (dst_row, &(r0, r1, wr)) in dst.chunks_exact_mut(ow).zip(&rows) {
                    let (top, bottom) = (&src[r0 * w..(r0 + 1) * w], &src[r1 * w..(r1 + 1) * w]);
                    for (d, &(c0, c1, wc)) in dst_row.iter_mut().zip(&cols) {
                        let upper = (1.0 - wc) * top[c0] + wc * top[c1];
                        let lower = (1.0 - wc) * bottom[c0] + wc * bottom[c1];
                        *d = (1.0 - wr) * upper + wr * lower;
                    }
                }
            });
        Ok((CpuStorage::F32(out), Shape::from((b, c, oh, ow))))
    }
}

/// `x` (B, C, h, w) resized bilinearly: this kernel for f32 CPU tensors without a gradient,
/// candle's elsewhere.
pub fn resize_bilinear(
    x: &candle_core::Tensor,
    out_h: usize,
    out_w: usize,
    align_corners: bool,
) -> candle_core::Result<candle_core::Tensor> {
    if x.device().is_cpu() && x.dtype() == candle_core::DType::F32 && !x.track_op() {
        return x.contiguous()?.apply_op1_no_bwd(&Bilinear {
            out_h,
            out_w,
            align_corners,
        });
    }
    x.upsample_bilinear2d(out_h, out_w, align_corners)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};

    #[test]
    fn equals_candles_kernel_both_ways_on_odd_sizes() {
        let x: Vec<f32> = (0..2 * 3 * 5 * 7)
            .map(|i| ((i * 37) % 11) as f32 * 0.3 - 1.0)
            .collect();
        let x = Tensor::from_vec(x, (2, 3, 5, 7), &Device::Cpu).unwrap();
        for align in [false, true] {
            for (oh, ow) in [(10, 14), (20, 9), (5, 7), (3, 4), (1, 1), (11, 1)] {
                let want = x.upsample_bilinear2d(oh, ow, align).unwrap();
                let got = resize_bilinear(&x, oh, ow, align).unwrap();
                let d = crate::compare::max_abs(&(want - got).unwrap()).unwrap();
                assert!(d < 1e-5, "{oh}×{ow} align_corners={align}: {d}");
            }
        }
    }
}
