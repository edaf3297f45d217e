//! One view at a training resolution: the image and depth map cropped around the principal
//! point to the target aspect ratio (`principal_point_centered`), then resized; the intrinsics
//! follow the crop and the resize exactly.

use super::scene::SceneView;
use crate::error::{Result, TrainError};
use geoff3d_core::{Pinhole, Se3};
use geoff3d_io::depth::read_depth;

/// A view's data at the sample's resolution.
#[derive(Debug, Clone)]
pub struct ViewAtResolution {
    /// RGB in [0, 1], planar (3, H, W).
    pub rgb: Vec<f32>,
    /// z-depth (H, W), 0 = invalid.
    pub depth: Vec<f32>,
    /// Intrinsics at W×H, pixel centres at +0.5.
    pub k: Pinhole,
    pub c2w: Se3,
}

/// The integer crop box (x0, y0, width, height) of aspect `aspect` = W/H centred on the
/// principal point as far as the image allows.
fn crop_box(k: &Pinhole, aspect: f64) -> (u32, u32, u32, u32) {
    let (w0, h0) = (k.width as f64, k.height as f64);
    let half_w_room = k.cx.min(w0 - k.cx).max(1.0);
    let half_h_room = k.cy.min(h0 - k.cy).max(1.0);
    let half_w = half_w_room.min(half_h_room * aspect);
    let half_h = half_w / aspect;
    let cw = (2.0 * half_w).round().clamp(1.0, w0) as u32;
    let ch = (2.0 * half_h).round().clamp(1.0, h0) as u32;
    let x0 = (k.cx - cw as f64 / 2.0).round().clamp(0.0, w0 - cw as f64) as u32;
    let y0 = (k.cy - ch as f64 / 2.0).round().clamp(0.0, h0 - ch as f64) as u32;
    (x0, y0, cw, ch)
}

/// Reads `view` and renders it at `width × height`.
pub fn render(view: &SceneView, width: u32, height: u32) -> Result<ViewAtResolution> {
    let (x0, y0, cw, ch) = crop_box(&view.k, width as f64 / height as f64);
    let image = image::open(&view.image)
        .map_err(|e| TrainError::Data {
            path: view.image.clone(),
            reason: format!("cannot decode: {e}"),
        })?
        .to_rgb8();
    if (image.width(), image.height()) != (view.k.width, view.k.height) {
        return Err(TrainError::Data {
            path: view.image.clone(),
            reason: format!(
                "{}×{} pixels, the camera file says {}×{}",
                image.width(),
                image.height(),
                view.k.width,
                view.k.height
            ),
        });
    }
    let cropped = image::imageops::crop_imm(&image, x0, y0, cw, ch).to_image();
    let resized = image::imageops::resize(
        &cropped,
        width,
        height,
        image::imageops::FilterType::Triangle,
    );
    let px = (width * height) as usize;
    let mut rgb = vec![0f32; 3 * px];
    for (i, p) in resized.pixels().enumerate() {
        for c in 0..3 {
            rgb[c * px + i] = p[c] as f32 / 255.0;
        }
    }
    let full = read_depth(&view.depth)?;
    if (full.width, full.height) != (view.k.width, view.k.height) {
        return Err(TrainError::Data {
            path: view.depth.clone(),
            reason: format!(
                "depth map {}×{}, the image is {}×{}",
                full.width, full.height, view.k.width, view.k.height
            ),
        });
    }
    // Nearest sample of the crop at each output pixel centre (depth must not be blended across
    // edges).
    let mut depth = vec![0f32; px];
    for v in 0..height {
        let sy = y0 + ((v as f64 + 0.5) * ch as f64 / height as f64) as u32;
        for u in 0..width {
            let sx = x0 + ((u as f64 + 0.5) * cw as f64 / width as f64) as u32;
            let z =
                full.data[(sy.min(full.height - 1) * full.width + sx.min(full.width - 1)) as usize];
            depth[(v * width + u) as usize] = if z.is_finite() && z > 0.0 { z } else { 0.0 };
        }
    }
    let sx = width as f64 / cw as f64;
    let sy = height as f64 / ch as f64;
    let k = Pinhole::new(
        view.k.fx * sx,
        view.k.fy * sy,
        (view.k.cx - x0 as f64) * sx,
        (view.k.cy - y0 as f64) * sy,
        width,
        height,
    );
    Ok(ViewAtResolution {
        rgb,
        depth,
        k,
        c2w: view.c2w,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_is_centred_on_the_principal_point_with_the_target_aspect() {
        let k = Pinhole::new(400.0, 400.0, 259.0, 196.0, 518, 392);
        let (x0, y0, w, h) = crop_box(&k, 1.0);
        assert_eq!((w, h), (392, 392));
        assert_eq!((x0, y0), (63, 0));
        let (x0, y0, w, h) = crop_box(&k, 224.0 / 70.0);
        assert_eq!(w, 518);
        assert_eq!(h, 162);
        assert_eq!(x0, 0);
        assert_eq!(y0, 115);
    }
}
