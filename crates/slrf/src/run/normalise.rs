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
            let (w, h) = (w as usize, h as usize);
            // The pinhole's rays by column and by row: the values of `pixel_ray`, found once.
            let pin_x: Vec<f64> = (0..w as u32)
                .map(|u| p.intrinsics.pixel_ray(u, 0).x)
                .collect();
            let pin_y: Vec<f64> = (0..h as u32)
                .map(|v| p.intrinsics.pixel_ray(0, v).y)
                .collect();
            // The ray of pixel `i`'s predicted point, where it has one (valid depth, in front).
            let predicted_ray = |i: usize| -> Option<(f64, f64)> {
                let q = p.points[i];
                let world = self.backward(&Vec3::new(q[0] as f64, q[1] as f64, q[2] as f64));
                let cam = w2c.apply(&world);
                (depth.data[i] > 0.0 && cam.z > 0.0 && cam.iter().all(|x| x.is_finite()))
                    .then(|| (cam.x / cam.z, cam.y / cam.z))
            };
            // First only whether any ray leaves the pinhole's (none, for most predictors: then
            // nothing is stored), then the rays.
            let off_pinhole = self.any_ray_off_pinhole(&w2c, &p.points, &depth, &pin_x, &pin_y);
            off_pinhole.then(|| {
                (0..n)
                    .map(|i| {
                        let (rx, ry) = predicted_ray(i).unwrap_or((pin_x[i % w], pin_y[i / w]));
                        [rx as f32, ry as f32]
                    })
                    .collect()
            })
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

    /// Whether a predicted point (normalised frame, with a depth) leaves the pinhole ray of its
    /// pixel (`pin_x` by column, `pin_y` by row) by more than [`RAY_TOLERANCE`] in x/z or y/z.
    /// The camera-frame point comes from one transform (`w2c` after [`Self::backward`]) and the
    /// test is |x − r·z| > tol·z, which is the ray test up to rounding without its two
    /// divisions; branch-free along a row, it vectorises (2.5× faster than the test per ray).
    fn any_ray_off_pinhole(
        &self,
        w2c: &Se3,
        points: &[[f32; 3]],
        depth: &Map2,
        pin_x: &[f64],
        pin_y: &[f64],
    ) -> bool {
        let r = w2c.r * self.scale;
        let t = w2c.r * self.centre + w2c.t;
        let m: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)]));
        let w = pin_x.len();
        if w == 0 {
            // An empty map (a malformed prediction, refused later) has no rays to test.
            return false;
        }
        points
            .chunks_exact(w)
            .zip(depth.data.chunks_exact(w))
            .zip(pin_y)
            .any(|((row, depths), &ry)| {
                let mut off = false;
                for ((q, &z_pred), &rx) in row.iter().zip(depths).zip(pin_x) {
                    let q = q.map(f64::from);
                    let cam: [f64; 3] = std::array::from_fn(|i| {
                        m[i][0] * q[0] + m[i][1] * q[1] + m[i][2] * q[2] + t[i]
                    });
                    let [x, y, z] = cam;
                    let has_ray =
                        z_pred > 0.0 && z > 0.0 && x.is_finite() && y.is_finite() && z.is_finite();
                    let deviation = (x - rx * z).abs().max((y - ry * z).abs());
                    off |= has_ray && deviation > RAY_TOLERANCE * z;
                }
                off
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A view's prediction: pose, intrinsics, depth (its size theirs), confidence 1 everywhere.
    fn prediction_of(
        c2w: Se3,
        k: geoff3d_core::Pinhole,
        depth: &[f32],
        points: Vec<[f32; 3]>,
    ) -> ViewPrediction {
        let map = |data: Vec<f32>| Map2 {
            width: k.width,
            height: k.height,
            data,
        };
        ViewPrediction {
            c2w,
            intrinsics: k,
            depth: map(depth.to_vec()),
            confidence: map(vec![1.0; depth.len()]),
            points,
        }
    }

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

    #[test]
    fn rays_are_kept_only_for_a_point_map_off_the_pinhole() {
        use geoff3d_core::Pinhole;
        let (w, h) = (5u32, 4u32);
        let k = Pinhole::new(4.0, 4.5, 2.4, 1.9, w, h);
        let norm = Normalisation {
            centre: Vec3::new(10.0, -3.0, 50.0),
            scale: 2.5,
        };
        // Camera at the normalised origin looking down +z; depth 2 everywhere but one hole.
        let c2w = Se3::identity();
        let depth: Vec<f32> = (0..w * h).map(|i| if i == 7 { 0.0 } else { 2.0 }).collect();
        let on_pinhole: Vec<[f32; 3]> = (0..w * h)
            .map(|i| {
                let r = k.pixel_ray(i % w, i / w);
                [(2.0 * r.x) as f32, (2.0 * r.y) as f32, 2.0]
            })
            .collect();
        let prediction = |points| prediction_of(c2w, k, &depth, points);
        let a = norm.denormalise(&prediction(on_pinhole.clone())).unwrap();
        assert!(a.rays.is_none(), "a pinhole point map keeps no rays");
        assert!(a.depth.data.iter().zip(&depth).all(|(&z, &d)| z == d * 2.5));
        // Pixel 12's point moved sideways by far more than the tolerance: every ray is kept,
        // the moved one as predicted, the hole's as the pinhole's.
        let mut off = on_pinhole;
        off[12][0] += 0.1;
        let rays = norm
            .denormalise(&prediction(off.clone()))
            .unwrap()
            .rays
            .unwrap();
        assert_eq!(rays.len(), (w * h) as usize);
        for (i, r) in rays.iter().enumerate() {
            let pin = k.pixel_ray(i as u32 % w, i as u32 / w);
            let expected = if i == 7 {
                [pin.x as f32, pin.y as f32]
            } else {
                [off[i][0] / 2.0, off[i][1] / 2.0]
            };
            assert!(
                (r[0] - expected[0]).abs() < 1e-6 && (r[1] - expected[1]).abs() < 1e-6,
                "{i}: {r:?} vs {expected:?}"
            );
        }
        assert!((rays[12][0] - off[12][0] / 2.0).abs() < 1e-6);
    }

    #[test]
    fn a_ray_is_off_the_pinhole_past_the_tolerance_whatever_the_camera() {
        use geoff3d_core::rotation::{rot_x, rot_z};
        use geoff3d_core::Pinhole;
        let (w, h) = (7u32, 5u32);
        let k = Pinhole::new(6.0, 6.5, 3.4, 2.6, w, h);
        let norm = Normalisation {
            centre: Vec3::new(391_000.0, 5_000_100.0, 250.0),
            scale: 41.5,
        };
        // A tilted, yawed camera away from the normalised origin; depths 0.8-1.6.
        let c2w = Se3::new(rot_z(0.7) * rot_x(2.9), Vec3::new(0.3, -0.2, 1.1));
        let depth: Vec<f32> = (0..w * h).map(|i| 0.8 + 0.025 * i as f32).collect();
        // Pixel 23's point moved along the camera's x by `shift` of its depth (in x/z).
        let points = |shift: f64| -> Vec<[f32; 3]> {
            (0..w * h)
                .map(|i| {
                    let r = k.pixel_ray(i % w, i / w);
                    let z = depth[i as usize] as f64;
                    let x = if i == 23 { r.x + shift } else { r.x };
                    let p = c2w.apply(&Vec3::new(x * z, r.y * z, z));
                    [p.x as f32, p.y as f32, p.z as f32]
                })
                .collect()
        };
        let prediction = |points| prediction_of(c2w, k, &depth, points);
        // f32 points hold x/z to about 1e-7: far inside the tolerance of 1e-4.
        // A map without columns is no reason to fail here.
        let empty = ViewPrediction {
            depth: Map2 {
                width: 0,
                height: h,
                data: Vec::new(),
            },
            confidence: Map2 {
                width: 0,
                height: h,
                data: Vec::new(),
            },
            ..prediction(Vec::new())
        };
        assert!(norm.denormalise(&empty).unwrap().rays.is_none());
        for (shift, kept) in [
            (0.0, false),
            (0.4e-4, false),
            (-0.4e-4, false),
            (3e-4, true),
            (-3e-4, true),
        ] {
            let a = norm.denormalise(&prediction(points(shift))).unwrap();
            assert_eq!(a.rays.is_some(), kept, "shift {shift}");
            if let Some(rays) = a.rays {
                let pin = k.pixel_ray(23 % w, 23 / w);
                assert!((rays[23][0] as f64 - (pin.x + shift)).abs() < 1e-5);
            }
        }
    }
}
