//! Antialiased bicubic resizing of the DINOv2 position-embedding grid, as PyTorch's
//! `interpolate(mode='bicubic', antialias=True)`: separable PIL-style resampling with the Keys
//! cubic (a = −0.5), support scaled by the downsampling factor, weights normalised to 1 and
//! truncated at the borders. Ordinary bicubic gives visibly different embeddings.

/// Keys cubic convolution kernel with a = −0.5.
fn cubic(x: f64) -> f64 {
    const A: f64 = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * A
    } else {
        0.0
    }
}

/// Resampling weights from `n_in` samples to `n_out`: per output, (first input index, weights).
pub fn aa_bicubic_weights(n_in: usize, n_out: usize) -> Vec<(usize, Vec<f64>)> {
    let scale = n_in as f64 / n_out as f64;
    let support = 2.0 * scale.max(1.0);
    let inv = if scale >= 1.0 { 1.0 / scale } else { 1.0 };
    (0..n_out)
        .map(|i| {
            let centre = scale * (i as f64 + 0.5);
            let lo = ((centre - support + 0.5).floor().max(0.0)) as usize;
            let hi = ((centre + support + 0.5).floor() as usize).min(n_in);
            let mut w: Vec<f64> = (lo..hi)
                .map(|j| cubic((j as f64 - centre + 0.5) * inv))
                .collect();
            let total: f64 = w.iter().sum();
            if total != 0.0 {
                w.iter_mut().for_each(|v| *v /= total);
            }
            (lo, w)
        })
        .collect()
}

/// Resize a channels-last grid `src` (gh × gw × c) to (h × w × c).
pub fn resize_grid(src: &[f32], gh: usize, gw: usize, c: usize, h: usize, w: usize) -> Vec<f32> {
    let wx = aa_bicubic_weights(gw, w);
    let wy = aa_bicubic_weights(gh, h);
    // Horizontal pass first, then vertical, both in f64.
    let mut tmp = vec![0f64; gh * w * c];
    for y in 0..gh {
        for (ox, (lo, ws)) in wx.iter().enumerate() {
            let out = &mut tmp[(y * w + ox) * c..(y * w + ox + 1) * c];
            for (k, &wt) in ws.iter().enumerate() {
                let s = &src[(y * gw + lo + k) * c..(y * gw + lo + k + 1) * c];
                out.iter_mut()
                    .zip(s)
                    .for_each(|(o, &v)| *o += wt * v as f64);
            }
        }
    }
    let mut dst = vec![0f32; h * w * c];
    for (oy, (lo, ws)) in wy.iter().enumerate() {
        for x in 0..w {
            let out = &mut dst[(oy * w + x) * c..(oy * w + x + 1) * c];
            let mut acc = vec![0f64; c];
            for (k, &wt) in ws.iter().enumerate() {
                let s = &tmp[((lo + k) * w + x) * c..((lo + k) * w + x + 1) * c];
                acc.iter_mut().zip(s).for_each(|(a, &v)| *a += wt * v);
            }
            out.iter_mut().zip(&acc).for_each(|(o, &a)| *o = a as f32);
        }
    }
    dst
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_sum_to_one_and_identity_at_scale_one() {
        for (lo, w) in aa_bicubic_weights(37, 3) {
            assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12, "lo {lo}");
        }
        let src: Vec<f32> = (0..5 * 4).map(|i| i as f32 * 0.37).collect();
        assert_eq!(resize_grid(&src, 5, 4, 1, 5, 4), src);
    }

    #[test]
    fn downsampling_averages_a_constant_to_itself() {
        let src = vec![2.5f32; 37 * 37 * 2];
        for v in resize_grid(&src, 37, 37, 2, 3, 4) {
            assert!((v - 2.5).abs() < 1e-6);
        }
    }
}
