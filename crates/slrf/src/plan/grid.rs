//! A synthetic lawnmower survey laid out in memory (no files): nadir cameras flying
//! alternating strips with ~75 % forward and ~60 % side overlap. Used by the planner's tests
//! and by `geoff3d bench plan`.

use geoff3d_core::rotation::c2w_from_yaw_pitch_roll_deg;
use geoff3d_core::{Pinhole, Vec3};
use geoff3d_io::scene::{Frame, IntrinsicsSource, Scene, SceneKind, SceneMeta, View};
use std::path::PathBuf;

/// Camera of the grid: 4000×3000 px, 67° horizontal field of view.
pub fn grid_camera() -> Pinhole {
    Pinhole::new(3000.0, 3000.0, 2000.0, 1500.0, 4000, 3000)
}

/// `n` views at `altitude` m above flat ground (z = 0), strips along +x (north-east free).
pub fn grid_scene(n: usize, altitude: f64) -> Scene {
    let k = grid_camera();
    // Footprint: along-track (image height) = H·h/f, across (image width) = W·h/f.
    let along = k.height as f64 * altitude / k.fy;
    let across = k.width as f64 * altitude / k.fx;
    let step = 0.25 * along;
    let spacing = 0.4 * across;
    let per_strip = ((n as f64 * spacing / step).sqrt().ceil() as usize).max(1);
    let views = (0..n)
        .map(|i| {
            let strip = i / per_strip;
            let j = i % per_strip;
            let forward = strip.is_multiple_of(2);
            let pos = if forward { j } else { per_strip - 1 - j } as f64 * step;
            // Heading east (yaw 90) on even strips, west (yaw 270) on odd ones.
            let yaw = if forward { 90.0 } else { 270.0 };
            let mut v = View::new(format!("g{i:07}.jpg"));
            v.width = k.width;
            v.height = k.height;
            v.translation_prior = Some(Vec3::new(pos, strip as f64 * spacing, altitude));
            v.rotation_prior = Some(c2w_from_yaw_pitch_roll_deg(yaw, -90.0, 0.0));
            v.intrinsics = Some(k);
            v.intrinsics_source = IntrinsicsSource::PriorsCsv;
            v.height_above_ground = Some(altitude);
            v
        })
        .collect();
    Scene {
        root: PathBuf::from("synthetic-grid"),
        kind: SceneKind::PriorsOnly,
        frame: Frame::Local,
        meta: SceneMeta::default(),
        views,
        notes: vec!["synthetic lawnmower grid (in memory)".into()],
        warnings: Vec::new(),
    }
}
