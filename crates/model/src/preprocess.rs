//! Image preprocessing for the networks: the working size (longest side 518 with sides
//! multiples of 14, or Pi3's 255,000-pixel budget), Lanczos3 resizing of RGB images, RGB in
//! [0, 1] planes, intrinsics scaled per axis and depth priors resized nearest.

use crate::error::{ModelError, Result};
use fast_image_resize::{images::Image, FilterType, PixelType, ResizeAlg, ResizeOptions, Resizer};
use geoff3d_core::predictor::{Map2, RgbImage};
use geoff3d_core::Pinhole;

/// How the working resolution is chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SizeRule {
    /// Longest side at most this many pixels, each side rounded down to a multiple of the patch
    /// (the GeoFF3D benchmark rule; 518).
    MaxSide(u32),
    /// Pi3's pixel budget (255,000): closest patch grid of the same aspect within the budget.
    PixelBudget(u32),
}

/// The working size of a `width × height` image.
pub fn working_size(width: u32, height: u32, rule: SizeRule, patch: u32) -> (u32, u32) {
    match rule {
        SizeRule::MaxSide(max) => geoff3d_core::camera::working_size(width, height, max, patch),
        SizeRule::PixelBudget(limit) => {
            let (w, h) = (width.max(1) as f64, height.max(1) as f64);
            let s = (limit as f64 / (w * h)).sqrt();
            let p = patch as f64;
            let mut k = ((w * s / p).round() as u64).max(1);
            let mut m = ((h * s / p).round() as u64).max(1);
            let pp = patch as u64 * patch as u64;
            while k * m * pp > limit as u64 && (k > 1 || m > 1) {
                if (k as f64 / m as f64) > w / h && k > 1 {
                    k -= 1;
                } else if m > 1 {
                    m -= 1;
                } else {
                    k -= 1;
                }
            }
            ((k * patch as u64) as u32, (m * patch as u64) as u32)
        }
    }
}

/// Resize an RGB image with Lanczos3 (the reference uses PIL's LANCZOS).
pub fn resize_rgb(img: &RgbImage, width: u32, height: u32) -> Result<RgbImage> {
    let bad = |reason: String| ModelError::Input {
        name: "image".into(),
        reason,
    };
    if img.data.len() != img.width as usize * img.height as usize * 3 {
        return Err(bad(format!(
            "{}×{} RGB image with {} bytes",
            img.width,
            img.height,
            img.data.len()
        )));
    }
    if img.width == width && img.height == height {
        return Ok(img.clone());
    }
    let src = Image::from_vec_u8(img.width, img.height, img.data.clone(), PixelType::U8x3)
        .map_err(|e| bad(e.to_string()))?;
    let mut dst = Image::new(width, height, PixelType::U8x3);
    let opts = ResizeOptions::new().resize_alg(ResizeAlg::Convolution(FilterType::Lanczos3));
    Resizer::new()
        .resize(&src, &mut dst, &opts)
        .map_err(|e| bad(e.to_string()))?;
    Ok(RgbImage {
        width,
        height,
        data: dst.into_vec(),
    })
}

/// Planar RGB in [0, 1] (3 × H × W), the network's image input.
pub fn rgb_planes(img: &RgbImage) -> Vec<f32> {
    let n = img.width as usize * img.height as usize;
    let mut out = vec![0f32; 3 * n];
    for (i, px) in img.data.chunks_exact(3).enumerate().take(n) {
        for c in 0..3 {
            out[c * n + i] = px[c] as f32 / 255.0;
        }
    }
    out
}

/// Intrinsics of the resized image (per-axis scaling).
pub fn scale_intrinsics(k: &Pinhole, width: u32, height: u32) -> Pinhole {
    k.resized(width, height)
}

/// Depth prior at the working size (nearest: depth is never interpolated across edges).
pub fn resize_depth(depth: &Map2, width: u32, height: u32) -> Map2 {
    geoff3d_io::depth::resize_nearest(depth, width, height)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixel_budget_matches_reference_example() {
        // The Pi3 loader turns 640×480 into 574×434 (41×31 patches).
        assert_eq!(
            working_size(640, 480, SizeRule::PixelBudget(255_000), 14),
            (574, 434)
        );
        let (w, h) = working_size(4000, 3000, SizeRule::MaxSide(518), 14);
        assert_eq!((w % 14, h % 14), (0, 0));
        assert!(w <= 518 && h <= 518);
    }

    #[test]
    fn resize_keeps_a_flat_image_flat() {
        let img = RgbImage {
            width: 40,
            height: 30,
            data: [10u8, 120, 250].repeat(1200),
        };
        let out = resize_rgb(&img, 28, 14).unwrap();
        assert_eq!(
            (out.width, out.height, out.data.len()),
            (28, 14, 28 * 14 * 3)
        );
        assert!(out.data.chunks(3).all(|p| p == [10, 120, 250]));
        let planes = rgb_planes(&out);
        assert!(
            (planes[0] - 10.0 / 255.0).abs() < 1e-7
                && (planes[2 * 28 * 14] - 250.0 / 255.0).abs() < 1e-7
        );
    }
}
