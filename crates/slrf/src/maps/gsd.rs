//! Ground sample distance of a run's images at the working resolution (the resolution of the
//! depth maps the fused cloud comes from), for the default map resolution.

use geoff3d_core::{Pinhole, Se3};

/// Views looking more than this far from the nadir (cosine of the angle, ≈ 72°) are left out:
/// their footprint, and so their GSD, is ill-defined.
const MIN_DOWN_COSINE: f64 = 0.3;

/// Median over the cameras of (distance along the optical axis to the plane z = `ground`) /
/// focal length, in metres per pixel; `None` when no camera looks down at the plane.
pub fn median_gsd(cameras: &[(Se3, Pinhole)], ground: f64) -> Option<f64> {
    let gsds: Vec<f64> = cameras
        .iter()
        .filter_map(|(c2w, k)| {
            let axis = c2w.apply_dir(&geoff3d_core::Vec3::new(0.0, 0.0, 1.0));
            let down = -axis.z;
            let above = c2w.t.z - ground;
            let f = 0.5 * (k.fx + k.fy);
            (down > MIN_DOWN_COSINE && above > 0.0 && f > 0.0).then(|| above / down / f)
        })
        .collect();
    geoff3d_core::stats::median(&gsds)
}

#[cfg(test)]
mod tests {
    use super::*;
    use geoff3d_core::{Mat3, Vec3};

    #[test]
    fn nadir_camera_gsd_is_height_over_focal_length() {
        // Camera axes x right, y down, z forward: looking straight down.
        let nadir = Se3::new(
            Mat3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0),
            Vec3::new(5.0, 2.0, 110.0),
        );
        let k = Pinhole::new(500.0, 500.0, 256.0, 192.0, 512, 384);
        let sideways = Se3::new(Mat3::identity(), Vec3::new(0.0, 0.0, 100.0));
        let gsd = median_gsd(&[(nadir, k), (sideways, k)], 10.0).unwrap();
        assert!((gsd - 0.2).abs() < 1e-12, "{gsd}");
        assert_eq!(median_gsd(&[(sideways, k)], 10.0), None);
    }
}
