//! Pinhole cameras: projection, rays through pixel centres, rescaling between resolutions.

use crate::{Mat3, Vec3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels of an image `width × height`. Pixel (u, v) (integers, column
/// and row) covers [u, u+1) × [v, v+1): its centre is (u + 0.5, v + 0.5).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pinhole {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

impl Pinhole {
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64, width: u32, height: u32) -> Self {
        Self {
            fx,
            fy,
            cx,
            cy,
            width,
            height,
        }
    }

    /// A camera with the principal point at the image centre and the given horizontal field of
    /// view (degrees), square pixels.
    pub fn from_hfov_deg(hfov_deg: f64, width: u32, height: u32) -> Self {
        let f = 0.5 * width as f64 / (0.5 * hfov_deg.to_radians()).tan();
        Self::new(f, f, 0.5 * width as f64, 0.5 * height as f64, width, height)
    }

    pub fn k(&self) -> Mat3 {
        Mat3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Horizontal field of view in degrees.
    pub fn hfov_deg(&self) -> f64 {
        (2.0 * (0.5 * self.width as f64 / self.fx).atan()).to_degrees()
    }

    /// Direction (camera frame, z = 1) of the ray through continuous image coordinates (x, y).
    pub fn ray_at(&self, x: f64, y: f64) -> Vec3 {
        Vec3::new((x - self.cx) / self.fx, (y - self.cy) / self.fy, 1.0)
    }

    /// Ray (camera frame, z = 1) through the centre of integer pixel (u, v).
    pub fn pixel_ray(&self, u: u32, v: u32) -> Vec3 {
        self.ray_at(u as f64 + 0.5, v as f64 + 0.5)
    }

    /// Continuous image coordinates of a camera-frame point, `None` behind the camera.
    pub fn project(&self, p_cam: &Vec3) -> Option<(f64, f64)> {
        if !(p_cam.z > 0.0) {
            return None;
        }
        Some((
            self.fx * p_cam.x / p_cam.z + self.cx,
            self.fy * p_cam.y / p_cam.z + self.cy,
        ))
    }

    /// Camera-frame point at z-depth `z` through the centre of pixel (u, v).
    pub fn unproject_pixel(&self, u: u32, v: u32, z: f64) -> Vec3 {
        self.pixel_ray(u, v) * z
    }

    /// The same camera at another resolution: focal lengths and principal point scale per axis
    /// (the image is resized, not cropped).
    pub fn resized(&self, width: u32, height: u32) -> Pinhole {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Pinhole::new(
            self.fx * sx,
            self.fy * sy,
            self.cx * sx,
            self.cy * sy,
            width,
            height,
        )
    }

    pub fn is_valid(&self) -> bool {
        [self.fx, self.fy, self.cx, self.cy]
            .iter()
            .all(|v| v.is_finite())
            && self.fx > 0.0
            && self.fy > 0.0
            && self.width > 0
            && self.height > 0
    }
}

/// Working resolution of the networks (GeoFF3D benchmark rule): scale so the longest side is at
/// most `max_side`, round each side, then round each side down to a multiple of `patch`
/// (never below one patch).
pub fn working_size(width: u32, height: u32, max_side: u32, patch: u32) -> (u32, u32) {
    let longest = width.max(height).max(1) as f64;
    let scale = if longest > max_side as f64 {
        max_side as f64 / longest
    } else {
        1.0
    };
    let round_down = |x: u32| -> u32 {
        let scaled = (x as f64 * scale).round() as u32;
        ((scaled / patch) * patch).max(patch)
    };
    (round_down(width), round_down(height))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixel_centre_convention() {
        let cam = Pinhole::new(100.0, 100.0, 2.0, 2.0, 4, 4);
        // Pixel (1, 1) has centre (1.5, 1.5): half a pixel up-left of the principal point.
        let r = cam.pixel_ray(1, 1);
        assert!((r - Vec3::new(-0.005, -0.005, 1.0)).norm() < 1e-15);
        // Projection of that ray lands back on the pixel centre.
        let (x, y) = cam.project(&(r * 7.0)).unwrap();
        assert!((x - 1.5).abs() < 1e-12 && (y - 1.5).abs() < 1e-12);
        assert!(cam.project(&Vec3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn hfov_round_trip_and_resize() {
        let cam = Pinhole::from_hfov_deg(60.0, 640, 480);
        assert!((cam.hfov_deg() - 60.0).abs() < 1e-10);
        let small = cam.resized(320, 120);
        assert_eq!((small.width, small.height), (320, 120));
        assert!(
            (small.fx - cam.fx * 0.5).abs() < 1e-12 && (small.fy - cam.fy * 0.25).abs() < 1e-12
        );
        assert!((small.hfov_deg() - 60.0).abs() < 1e-10);
    }

    #[test]
    fn working_size_follows_benchmark_rule() {
        // 4000×3000 → 518×389 → 518×378 (the reference's example).
        assert_eq!(working_size(4000, 3000, 518, 14), (518, 378));
        assert_eq!(working_size(5280, 3956, 518, 14), (518, 378));
        assert_eq!(working_size(100, 50, 518, 14), (98, 42));
        assert_eq!(working_size(5, 5, 518, 14), (14, 14));
    }
}
