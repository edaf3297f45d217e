//! Augmentations (SPEC-TRAIN §1–2): the world-frame transform shared by the views of a sample,
//! and the photometric jitter of the images.

use geoff3d_core::rng::Rng;
use geoff3d_core::{Se3, Vec3};
use rand::Rng as _;

/// The world transform of one sample: p' = R·(s·(p − a + δ)), a yaw about the world z axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldAugmentation {
    /// Anchor: the mean camera centre of the sample.
    pub anchor: Vec3,
    /// Yaw in radians, U(−π, π).
    pub yaw: f64,
    /// Shift before scaling, U(−10, 10)³ in scene units.
    pub shift: Vec3,
    /// Scale, U(0.9, 1.2).
    pub scale: f64,
}

impl WorldAugmentation {
    /// Draws the transform for cameras `c2w`, in the reference's order: angles, shift, scale.
    pub fn draw(rng: &mut Rng, c2w: &[Se3]) -> Self {
        let anchor = c2w.iter().map(|p| p.t).sum::<Vec3>() / c2w.len().max(1) as f64;
        let yaw = rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI);
        let shift = Vec3::new(
            rng.gen_range(-10.0..10.0),
            rng.gen_range(-10.0..10.0),
            rng.gen_range(-10.0..10.0),
        );
        let scale = rng.gen_range(0.9..1.2);
        Self {
            anchor,
            yaw,
            shift,
            scale,
        }
    }

    /// No change (evaluation, or tests).
    pub fn identity() -> Self {
        Self {
            anchor: Vec3::zeros(),
            yaw: 0.0,
            shift: Vec3::zeros(),
            scale: 1.0,
        }
    }

    fn rotation(&self) -> geoff3d_core::Mat3 {
        geoff3d_core::rotation::rot_z(self.yaw)
    }

    /// A world point.
    pub fn point(&self, p: &Vec3) -> Vec3 {
        self.rotation() * ((p - self.anchor + self.shift) * self.scale)
    }

    /// A camera-to-world pose: R' = R_aug·R, t' = R_aug·(s·(t − a + δ)).
    pub fn pose(&self, c2w: &Se3) -> Se3 {
        Se3::new(self.rotation() * c2w.r, self.point(&c2w.t))
    }
}

/// Photometric jitter of one image (planar RGB in [0, 1]). The reference names
/// `colorjitter+grayscale+gaublur` without its constants; these are the usual DUSt3R-family
/// values: brightness, contrast and saturation factors in [0.7, 1.3], [0.6, 1.4], [0.8, 1.2],
/// grayscale with probability 0.05, a Gaussian blur (σ in [0.1, 1.0]) with probability 0.1.
/// Hue is not jittered.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColorJitter {
    pub brightness: f32,
    pub contrast: f32,
    pub saturation: f32,
    pub grayscale: bool,
    pub blur_sigma: Option<f32>,
}

impl ColorJitter {
    pub fn draw(rng: &mut Rng) -> Self {
        Self {
            brightness: rng.gen_range(0.7..1.3),
            contrast: rng.gen_range(0.6..1.4),
            saturation: rng.gen_range(0.8..1.2),
            grayscale: rng.gen::<f64>() < 0.05,
            blur_sigma: (rng.gen::<f64>() < 0.1).then(|| rng.gen_range(0.1..1.0)),
        }
    }

    /// Applies the jitter in place to a planar (3, H, W) image.
    pub fn apply(&self, rgb: &mut [f32], width: usize, height: usize) {
        let px = width * height;
        let luma =
            |rgb: &[f32], i: usize| 0.299 * rgb[i] + 0.587 * rgb[px + i] + 0.114 * rgb[2 * px + i];
        rgb.iter_mut()
            .for_each(|v| *v = (*v * self.brightness).clamp(0.0, 1.0));
        let mean = (0..px).map(|i| luma(rgb, i)).sum::<f32>() / px.max(1) as f32;
        rgb.iter_mut()
            .for_each(|v| *v = ((*v - mean) * self.contrast + mean).clamp(0.0, 1.0));
        let saturation = if self.grayscale { 0.0 } else { self.saturation };
        for i in 0..px {
            let y = luma(rgb, i);
            for c in 0..3 {
                let v = &mut rgb[c * px + i];
                *v = ((*v - y) * saturation + y).clamp(0.0, 1.0);
            }
        }
        if let Some(sigma) = self.blur_sigma {
            for c in 0..3 {
                blur_plane(&mut rgb[c * px..(c + 1) * px], width, height, sigma);
            }
        }
    }
}

/// Separable Gaussian blur (radius ⌈3σ⌉, edges clamped) of one plane.
fn blur_plane(plane: &mut [f32], width: usize, height: usize, sigma: f32) {
    let radius = (3.0 * sigma).ceil() as isize;
    let weights: Vec<f32> = (-radius..=radius)
        .map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let total: f32 = weights.iter().sum();
    let weights: Vec<f32> = weights.iter().map(|w| w / total).collect();
    let mut tmp = vec![0f32; plane.len()];
    convolve_axis(plane, &mut tmp, (width, height), &weights, radius, true);
    convolve_axis(&tmp, plane, (width, height), &weights, radius, false);
}

/// One pass of a separable filter along x (`horizontal`) or y, edges clamped.
fn convolve_axis(
    src: &[f32],
    dst: &mut [f32],
    (width, height): (usize, usize),
    weights: &[f32],
    radius: isize,
    horizontal: bool,
) {
    for y in 0..height {
        for x in 0..width {
            let mut acc = 0.0;
            for (k, w) in weights.iter().enumerate() {
                let d = k as isize - radius;
                let (sx, sy) = if horizontal {
                    ((x as isize + d).clamp(0, width as isize - 1) as usize, y)
                } else {
                    (x, (y as isize + d).clamp(0, height as isize - 1) as usize)
                };
                acc += w * src[sy * width + sx];
            }
            dst[y * width + x] = acc;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn world_transform_keeps_z_up_and_moves_points_with_their_cameras() {
        let mut rng = Rng::seed_from_u64(3);
        let cams = [
            Se3::new(geoff3d_core::Mat3::identity(), Vec3::new(10.0, 0.0, 100.0)),
            Se3::new(geoff3d_core::Mat3::identity(), Vec3::new(30.0, 5.0, 100.0)),
        ];
        let aug = WorldAugmentation::draw(&mut rng, &cams);
        assert!((0.9..1.2).contains(&aug.scale));
        let p = Vec3::new(12.0, 3.0, 2.0);
        // The point seen by camera 0 stays where camera 0 sees it, scaled.
        let local = cams[0].inverse().apply(&p);
        let moved = aug.pose(&cams[0]);
        let again = moved.inverse().apply(&aug.point(&p));
        assert!((again - local * aug.scale).norm() < 1e-9);
        // Heights only scale and shift: the up axis is kept.
        let dz = aug.point(&Vec3::new(0.0, 0.0, 1.0)) - aug.point(&Vec3::zeros());
        assert!((dz - Vec3::new(0.0, 0.0, aug.scale)).norm() < 1e-12);
    }

    #[test]
    fn blur_keeps_constants_and_mass() {
        let mut flat = vec![0.5f32; 7 * 5];
        blur_plane(&mut flat, 7, 5, 0.8);
        assert!(flat.iter().all(|&v| (v - 0.5).abs() < 1e-6));
        let mut spike = vec![0f32; 9 * 9];
        spike[4 * 9 + 4] = 1.0;
        blur_plane(&mut spike, 9, 9, 0.7);
        assert!((spike.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        assert!(spike[4 * 9 + 4] < 1.0 && (spike[4 * 9 + 3] - spike[4 * 9 + 5]).abs() < 1e-7);
    }
}
