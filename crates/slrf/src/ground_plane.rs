//! The naive baseline predictor: cameras exactly at their priors, and every pixel's depth the
//! distance along its ray to the horizontal ground plane the planner uses for footprints
//! (SPEC-SLRF §1: relative altitude, `scene.json`, depth maps, or 0). What a network must beat
//! to have learnt anything about the scene's relief.

use geoff3d_core::predictor::{
    Capabilities, ChunkInput, ChunkPrediction, Map2, OutputFrame, PredictError, Predictor,
    ViewPrediction,
};
use geoff3d_core::{Se3, Vec3};

/// Depth to the plane z = `ground` (scene frame) from each view's priors.
pub struct GroundPlanePredictor {
    /// Ground height in the scene frame (m).
    pub ground: f64,
}

impl Predictor for GroundPlanePredictor {
    fn name(&self) -> String {
        "ground-plane".to_string()
    }

    fn capabilities(&self) -> Capabilities {
        Capabilities {
            translation_prior: true,
            rotation_prior: true,
            intrinsics_prior: true,
            depth_prior: false,
            output_frame: OutputFrame::World,
            max_views: usize::MAX,
            needs_images: false,
        }
    }

    fn predict(&self, input: &ChunkInput) -> Result<ChunkPrediction, PredictError> {
        // The plane in the chunk's normalised frame: z = (ground − centre.z)/scale.
        let plane = (self.ground - input.centre.z) / input.scale;
        let views = input
            .views
            .iter()
            .map(|v| {
                let missing = |what: &str| PredictError::BadView {
                    name: v.name.clone(),
                    reason: format!("the ground-plane baseline needs a {what} prior"),
                };
                let t = v.translation_prior.ok_or_else(|| missing("translation"))?;
                let r = v.rotation_prior.ok_or_else(|| missing("rotation"))?;
                let k = v.intrinsics.ok_or_else(|| missing("intrinsics"))?;
                let (w, h) = (v.width, v.height);
                let mut depth = Map2::zeros(w, h);
                let mut points = Vec::with_capacity((w * h) as usize);
                for y in 0..h {
                    for x in 0..w {
                        // Ray with camera z = 1, so the distance found is the z-depth.
                        let ray: Vec3 = r * k.pixel_ray(x, y);
                        let z = if ray.z < 0.0 {
                            (plane - t.z) / ray.z
                        } else {
                            0.0
                        };
                        let (z, p) = if z > 0.0 && z.is_finite() {
                            (z, t + ray * z)
                        } else {
                            (0.0, t)
                        };
                        depth.data[(y * w + x) as usize] = z as f32;
                        points.push([p.x as f32, p.y as f32, p.z as f32]);
                    }
                }
                let mut confidence = Map2::zeros(w, h);
                confidence.data.iter_mut().for_each(|c| *c = 1.0);
                Ok(ViewPrediction {
                    c2w: Se3::new(r, t),
                    intrinsics: k,
                    depth,
                    confidence,
                    points,
                })
            })
            .collect::<Result<_, PredictError>>()?;
        Ok(ChunkPrediction {
            frame: OutputFrame::World,
            views,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geoff3d_core::predictor::ChunkView;
    use geoff3d_core::Pinhole;

    #[test]
    fn a_nadir_camera_sees_the_plane_at_its_height_above_it() {
        // Nadir: camera z along world −z (OpenCV axes: x right, y down, z forward).
        let r = geoff3d_core::Mat3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
        let view = ChunkView {
            name: "a".into(),
            scene_index: 0,
            width: 4,
            height: 3,
            image: None,
            translation_prior: Some(Vec3::zeros()),
            rotation_prior: Some(r),
            intrinsics: Some(Pinhole::new(4.0, 4.0, 2.0, 1.5, 4, 3)),
            depth_prior: None,
            is_core: true,
        };
        let input = ChunkInput {
            chunk_id: 0,
            seed: 0,
            centre: Vec3::new(0.0, 0.0, 100.0),
            scale: 100.0,
            views: vec![view],
        };
        // Camera at 100 m, ground at 20 m: 0.8 below it in the normalised frame.
        let p = GroundPlanePredictor { ground: 20.0 }
            .predict(&input)
            .unwrap();
        for &z in &p.views[0].depth.data {
            assert!((z - 0.8).abs() < 1e-6);
        }
        for q in &p.views[0].points {
            assert!((q[2] + 0.8).abs() < 1e-6, "{q:?}");
        }
    }
}
