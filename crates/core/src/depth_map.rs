//! Per-pixel maps of a prediction: the confidence mask of SPEC-SLRF §4/§7 and the
//! unprojection of a z-depth map to 3-D points. Shared by inference (depth cache, correspondences),
//! fusion and the seam errors of the evaluation, so all of them keep exactly the same pixels.

use crate::predictor::Map2;
use crate::{Pinhole, Se3, Vec3};

/// Fraction of the least confident valid pixels a view drops (SPEC-SLRF §4).
pub const CONFIDENCE_DROP: f64 = 0.25;

/// Pixels worth keeping: finite depth > 0 with finite confidence, and confidence at or above
/// the `drop` quantile (numpy-linear) of the confidence over those valid pixels.
pub fn confidence_mask(depth: &Map2, confidence: &Map2, drop: f64) -> Vec<bool> {
    let t = confidence_threshold(depth, confidence, drop);
    confidence_mask_at(depth, confidence, t)
}

fn valid_pixel(z: f32, c: f32) -> bool {
    z.is_finite() && z > 0.0 && c.is_finite()
}

/// The confidence below which [`confidence_mask`] drops a valid pixel (`None`: it drops
/// none, for `drop` = 0 or a view without valid pixels).
pub fn confidence_threshold(depth: &Map2, confidence: &Map2, drop: f64) -> Option<f32> {
    if drop <= 0.0 {
        return None;
    }
    let values = depth
        .data
        .iter()
        .zip(&confidence.data)
        .filter(|&(&z, &c)| valid_pixel(z, c))
        .map(|(_, &c)| c);
    crate::stats::quantile_of_f32_values(values, drop).map(|t| t as f32)
}

/// [`confidence_mask`] with its threshold already known (from [`confidence_threshold`]).
pub fn confidence_mask_at(depth: &Map2, confidence: &Map2, threshold: Option<f32>) -> Vec<bool> {
    let t = threshold.unwrap_or(f32::NEG_INFINITY);
    depth
        .data
        .iter()
        .zip(&confidence.data)
        .map(|(&z, &c)| valid_pixel(z, c) && c >= t)
        .collect()
}

/// Camera-frame direction of each pixel as `(x/z, y/z)`: per-pixel rays when a predictor
/// gives them, else the pinhole's rays through the pixel centres.
pub enum PixelRays<'a> {
    Pinhole(&'a Pinhole),
    PerPixel(&'a [[f32; 2]]),
}

impl PixelRays<'_> {
    fn at(&self, u: u32, v: u32, width: u32) -> (f64, f64) {
        match self {
            PixelRays::Pinhole(k) => {
                let r = k.pixel_ray(u, v);
                (r.x, r.y)
            }
            PixelRays::PerPixel(rays) => {
                let r = rays[v as usize * width as usize + u as usize];
                (r[0] as f64, r[1] as f64)
            }
        }
    }
}

/// World points of the pixels selected by `keep` (all valid pixels when `None`), visiting
/// every `stride`-th pixel on both axes, row-major. Returns the pixel index with each point.
pub fn unproject_depth(
    c2w: &Se3,
    rays: &PixelRays,
    depth: &Map2,
    keep: Option<&[bool]>,
    stride: u32,
) -> Vec<(usize, Vec3)> {
    let mut out = Vec::new();
    for_each_unprojected(c2w, rays, depth, keep, stride, |i, p| out.push((i, p)));
    out
}

/// [`unproject_depth`] handing each pixel's index and point to `f` in the same order, for
/// passes that use the points at once rather than keep them.
pub fn for_each_unprojected(
    c2w: &Se3,
    rays: &PixelRays,
    depth: &Map2,
    keep: Option<&[bool]>,
    stride: u32,
    mut f: impl FnMut(usize, Vec3),
) {
    let stride = stride.max(1);
    let (w, h) = (depth.width, depth.height);
    for v in (0..h).step_by(stride as usize) {
        for u in (0..w).step_by(stride as usize) {
            let i = v as usize * w as usize + u as usize;
            let z = depth.data[i];
            let selected = match keep {
                Some(k) => k[i],
                None => z.is_finite() && z > 0.0,
            };
            if !selected {
                continue;
            }
            let (x, y) = rays.at(u, v, w);
            let z = z as f64;
            f(i, c2w.apply(&Vec3::new(x * z, y * z, z)));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(data: Vec<f32>, w: u32) -> Map2 {
        let h = data.len() as u32 / w;
        Map2 {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn mask_drops_the_least_confident_quarter_of_valid_pixels() {
        let depth = map(vec![1.0, 1.0, 1.0, 1.0, 0.0, f32::NAN, 1.0, 1.0, 1.0], 3);
        let conf = map(vec![1.0, 2.0, 3.0, 4.0, 9.0, 9.0, 5.0, 6.0, 7.0], 3);
        let m = confidence_mask(&depth, &conf, 0.25);
        // Valid confidences 1..7: the 0.25 quantile is 2.5.
        assert_eq!(
            m,
            vec![false, false, true, true, false, false, true, true, true]
        );
        let all = confidence_mask(&depth, &conf, 0.0);
        assert_eq!(all.iter().filter(|&&k| k).count(), 7);
    }

    #[test]
    fn unprojection_inverts_projection() {
        let k = Pinhole::new(50.0, 50.0, 20.0, 15.0, 40, 30);
        let c2w = Se3::new(crate::rotation::rot_z(0.3), Vec3::new(1.0, 2.0, 3.0));
        let depth = Map2 {
            width: 40,
            height: 30,
            data: vec![7.0; 1200],
        };
        let pts = unproject_depth(&c2w, &PixelRays::Pinhole(&k), &depth, None, 4);
        assert_eq!(pts.len(), 10 * 8);
        for (i, p) in pts {
            let (u, v) = ((i % 40) as f64 + 0.5, (i / 40) as f64 + 0.5);
            let pc = c2w.inverse().apply(&p);
            let (pu, pv) = k.project(&pc).unwrap();
            assert!((pu - u).abs() < 1e-9 && (pv - v).abs() < 1e-9);
            assert!((pc.z - 7.0).abs() < 1e-12);
        }
    }
}
