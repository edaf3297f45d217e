//! The normalisation of SPEC-SLRF §5 around the predictor, in f64: the predictor sees
//! `(t − c_T)/s_T` and `depth/s_T`, and its outputs come back as `points·s_T + c_T`,
//! `depth·s_T`, `translation·s_T + c_T`.

use geoff3d_core::predictor::{Map2, ViewPrediction};
use geoff3d_core::{Se3, Vec3};
use geoff3d_io::chunk_artifact::ArtifactView;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Normalisation {
    pub centre: Vec3,
    pub scale: f64,
}

/// Largest deviation (in `x/z`, `y/z`) between a predicted point map and the pinhole rays
/// before the artifact keeps per-pixel rays.
const RAY_TOLERANCE: f64 = 1e-4;

impl Normalisation {
    /// c_T = mean of the priors, s_T = mean distance to it (1 when below 1e-6).
    pub fn from_priors(priors: &[Vec3]) -> Normalisation {
        if priors.is_empty() {
            return Normalisation {
                centre: Vec3::zeros(),
                scale: 1.0,
            };
        }
        let n = priors.len() as f64;
        let centre = priors.iter().sum::<Vec3>() / n;
        let scale = priors.iter().map(|p| (p - centre).norm()).sum::<f64>() / n;
        Normalisation {
            centre,
            scale: if scale < 1e-6 { 1.0 } else { scale },
        }
    }

    pub fn forward(&self, p: &Vec3) -> Vec3 {
        (p - self.centre) / self.scale
    }

    pub fn backward(&self, p: &Vec3) -> Vec3 {
        p * self.scale + self.centre
    }

    /// Map one view's prediction back to metres; `None` when it is not finite.
    pub fn denormalise(&self, p: &ViewPrediction) -> Option<ArtifactView> {
        let c2w = Se3::new(p.c2w.r, self.backward(&p.c2w.t));
        if !c2w.is_finite() || !p.intrinsics.is_valid() {
            return None;
        }
        let (w, h) = (p.depth.width, p.depth.height);
        if (p.confidence.width, p.confidence.height) != (w, h) {
            return None;
        }
        let n = (w * h) as usize;
        let s = self.scale as f32;
        let depth = Map2 {
            width: w,
            height: h,
            data: p
                .depth
                .data
                .iter()
                .map(|&z| if z.is_finite() && z > 0.0 { z * s } else { 0.0 })
                .collect(),
        };
        // Per-pixel rays only when the point map is not the pinhole unprojection of the depth.
        let rays = if p.points.len() == n {
            let w2c = c2w.inverse();
            let mut rays = Vec::with_capacity(n);
            let mut off_pinhole = false;
            for v in 0..h {
                for u in 0..w {
                    let i = (v * w + u) as usize;
                    let q = p.points[i];
                    let world = self.backward(&Vec3::new(q[0] as f64, q[1] as f64, q[2] as f64));
                    let cam = w2c.apply(&world);
                    if depth.data[i] > 0.0 && cam.z > 0.0 && cam.iter().all(|x| x.is_finite()) {
                        let (rx, ry) = (cam.x / cam.z, cam.y / cam.z);
                        let pin = p.intrinsics.pixel_ray(u, v);
                        off_pinhole |= (rx - pin.x).abs().max((ry - pin.y).abs()) > RAY_TOLERANCE;
                        rays.push([rx as f32, ry as f32]);
                    } else {
                        let pin = p.intrinsics.pixel_ray(u, v);
                        rays.push([pin.x as f32, pin.y as f32]);
                    }
                }
            }
            off_pinhole.then_some(rays)
        } else {
            None
        };
        Some(ArtifactView {
            c2w,
            intrinsics: p.intrinsics,
            depth,
            confidence: p.confidence.clone(),
            rays,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_is_the_mean_distance_and_round_trips() {
        let pts = [Vec3::new(0.0, 0.0, 0.0), Vec3::new(4.0, 0.0, 0.0)];
        let n = Normalisation::from_priors(&pts);
        assert_eq!(n.centre, Vec3::new(2.0, 0.0, 0.0));
        assert_eq!(n.scale, 2.0);
        let p = Vec3::new(1.0, 2.0, 3.0);
        assert!((n.backward(&n.forward(&p)) - p).norm() < 1e-15);
        assert_eq!(Normalisation::from_priors(&[p, p]).scale, 1.0);
    }
}
