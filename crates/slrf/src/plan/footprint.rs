//! Footprints (SPEC-SLRF §1): the XY box and centre of the ground a view sees.
//!
//! - `prior-plane`: rays of a grid over the image, from the pose and intrinsics priors,
//!   intersected with the ground plane z = g. Rays above or near the horizon are cut at
//!   `horizon_cut ×` the height above ground (horizontal distance).
//! - `depth`: the scene's depth maps unprojected with a stride, box = per-axis 2–98 %
//!   quantiles, centre = median.

use geoff3d_core::stats::{median, quantile};
use geoff3d_core::{Mat3, Pinhole, Vec3};
use geoff3d_io::depth::read_depth;
use geoff3d_io::View;
use serde::{Deserialize, Serialize};

/// How footprints are computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum FootprintMode {
    #[default]
    PriorPlane,
    Depth,
}

/// Constants of the footprint stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FootprintSettings {
    pub mode: FootprintMode,
    /// Rays per image side for `prior-plane` (corners, edges and centre included).
    pub grid: usize,
    /// Ray length cap as a multiple of the height above ground.
    pub horizon_cut: f64,
    /// Horizontal field of view assumed when intrinsics are unknown (degrees).
    pub fallback_hfov_deg: f64,
    /// Pixel stride for `depth` footprints.
    pub depth_stride: u32,
    /// Per-axis quantile box for `depth` footprints.
    pub depth_quantiles: (f64, f64),
    /// Fewer valid samples than this and the depth footprint falls back to the camera point.
    pub min_depth_points: usize,
}

impl Default for FootprintSettings {
    fn default() -> Self {
        Self {
            mode: FootprintMode::PriorPlane,
            grid: 5,
            horizon_cut: 3.0,
            fallback_hfov_deg: 60.0,
            depth_stride: 8,
            depth_quantiles: (0.02, 0.98),
            min_depth_points: 32,
        }
    }
}

/// World XY box `[xmin, ymin, xmax, ymax]` and centre of the ground seen by one view.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Footprint {
    pub bbox: [f64; 4],
    pub centre: [f64; 2],
}

impl Footprint {
    /// A degenerate footprint at one point (used when nothing better is known).
    pub fn point(x: f64, y: f64) -> Self {
        Self {
            bbox: [x, y, x, y],
            centre: [x, y],
        }
    }
}

/// Intrinsics of a view, or the fallback field of view; the flag says whether it was assumed.
pub fn intrinsics_or_fallback(v: &View, hfov_deg: f64) -> (Pinhole, bool) {
    match v.intrinsics {
        Some(k) => (k, false),
        None => (
            Pinhole::from_hfov_deg(hfov_deg, v.width.max(1), v.height.max(1)),
            true,
        ),
    }
}

/// Ground point of a world ray from `c` along `d`, capped at `cap` metres horizontally.
fn ground_point(c: &Vec3, d: &Vec3, ground: f64, cap: f64) -> Option<[f64; 2]> {
    let horizontal = (d.x * d.x + d.y * d.y).sqrt();
    let hag = c.z - ground;
    if d.z < -1e-12 && hag > 0.0 {
        let t = (ground - c.z) / d.z;
        let p = c + d * t;
        let dist = ((p.x - c.x).powi(2) + (p.y - c.y).powi(2)).sqrt();
        if dist <= cap {
            return Some([p.x, p.y]);
        }
    }
    // At or above the horizon, or too far: cut at the cap along the ray's horizontal direction.
    if horizontal < 1e-12 {
        return None;
    }
    Some([c.x + d.x / horizontal * cap, c.y + d.y / horizontal * cap])
}

/// `prior-plane` footprint of a camera at `c` with rotation `r` (camera-to-world).
/// `None` when the camera is not above the ground.
pub fn prior_plane_footprint(
    c: &Vec3,
    r: &Mat3,
    k: &Pinhole,
    ground: f64,
    s: &FootprintSettings,
) -> Option<Footprint> {
    let hag = c.z - ground;
    if !(hag > 0.0) {
        return None;
    }
    let cap = s.horizon_cut * hag;
    let n = s.grid.max(2);
    let mut bbox = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for j in 0..n {
        for i in 0..n {
            let x = k.width as f64 * i as f64 / (n - 1) as f64;
            let y = k.height as f64 * j as f64 / (n - 1) as f64;
            let d = r * k.ray_at(x, y);
            if let Some(p) = ground_point(c, &d, ground, cap) {
                bbox[0] = bbox[0].min(p[0]);
                bbox[1] = bbox[1].min(p[1]);
                bbox[2] = bbox[2].max(p[0]);
                bbox[3] = bbox[3].max(p[1]);
            }
        }
    }
    if !bbox.iter().all(|v| v.is_finite()) {
        return None;
    }
    let principal = r * k.ray_at(k.cx, k.cy);
    let centre = ground_point(c, &principal, ground, cap)
        .unwrap_or([0.5 * (bbox[0] + bbox[2]), 0.5 * (bbox[1] + bbox[3])]);
    Some(Footprint { bbox, centre })
}

/// Footprint of a nadir camera of unknown heading: the box that holds the image footprint for
/// every heading (the circle through the image corners).
pub fn heading_free_nadir_footprint(c: &Vec3, k: &Pinhole, ground: f64) -> Option<Footprint> {
    let hag = c.z - ground;
    if !(hag > 0.0) {
        return None;
    }
    let hx = 0.5 * k.width as f64 / k.fx;
    let hy = 0.5 * k.height as f64 / k.fy;
    let r = hag * (hx * hx + hy * hy).sqrt();
    Some(Footprint {
        bbox: [c.x - r, c.y - r, c.x + r, c.y + r],
        centre: [c.x, c.y],
    })
}

/// World points of a view's depth map, from its pose and intrinsics priors (intrinsics rescaled
/// to the depth map's size), sampled every `stride` pixels; invalid depth is skipped.
pub fn depth_world_points(
    v: &View,
    stride: u32,
    fallback_hfov_deg: f64,
) -> Result<Vec<Vec3>, String> {
    let path = v.depth_path.as_ref().ok_or("no depth map")?;
    let depth = read_depth(path).map_err(|e| e.to_string())?;
    let c = v.translation_prior.ok_or("no position prior")?;
    let r = v.rotation_prior.ok_or("no rotation prior")?;
    let (k, _) = intrinsics_or_fallback(v, fallback_hfov_deg);
    let k = k.resized(depth.width, depth.height);
    let stride = stride.max(1) as usize;
    let mut out = Vec::new();
    for row in (0..depth.height).step_by(stride) {
        for col in (0..depth.width).step_by(stride) {
            let z = depth.get(col, row) as f64;
            if z > 0.0 {
                out.push(r * k.unproject_pixel(col, row, z) + c);
            }
        }
    }
    Ok(out)
}

/// `depth` footprint: world points of the view's depth map (pose and intrinsics priors),
/// sampled every `stride` pixels. `Err` says why it could not be computed.
pub fn depth_footprint(v: &View, s: &FootprintSettings) -> Result<Footprint, String> {
    let points = depth_world_points(v, s.depth_stride, s.fallback_hfov_deg)?;
    let xs: Vec<f64> = points.iter().map(|p| p.x).collect();
    let ys: Vec<f64> = points.iter().map(|p| p.y).collect();
    let c = v.translation_prior.ok_or("no position prior")?;
    if xs.len() < s.min_depth_points {
        return Err(format!("only {} valid depth samples", xs.len()));
    }
    let (qlo, qhi) = s.depth_quantiles;
    let q = |v: &[f64], p: f64| quantile(v, p).unwrap_or(f64::NAN);
    Ok(Footprint {
        bbox: [q(&xs, qlo), q(&ys, qlo), q(&xs, qhi), q(&ys, qhi)],
        centre: [median(&xs).unwrap_or(c.x), median(&ys).unwrap_or(c.y)],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use geoff3d_core::rotation::c2w_from_yaw_pitch_roll_deg;

    #[test]
    fn nadir_footprint_has_the_expected_size() {
        // 90° × 67.4° field of view at 100 m: half-widths 100 m and 66.7 m.
        let k = Pinhole::new(300.0, 300.0, 300.0, 200.0, 600, 400);
        let r = c2w_from_yaw_pitch_roll_deg(0.0, -90.0, 0.0);
        let c = Vec3::new(10.0, 20.0, 100.0);
        let f = prior_plane_footprint(&c, &r, &k, 0.0, &FootprintSettings::default()).unwrap();
        let want = [
            10.0 - 100.0,
            20.0 - 66.666_666,
            10.0 + 100.0,
            20.0 + 66.666_666,
        ];
        for (a, b) in f.bbox.iter().zip(want) {
            assert!((a - b).abs() < 1e-3, "{:?}", f.bbox);
        }
        assert!((f.centre[0] - 10.0).abs() < 1e-9 && (f.centre[1] - 20.0).abs() < 1e-9);
        // Heading 90 (east): the long image axis now runs north–south.
        let r = c2w_from_yaw_pitch_roll_deg(90.0, -90.0, 0.0);
        let f = prior_plane_footprint(&c, &r, &k, 0.0, &FootprintSettings::default()).unwrap();
        assert!(
            (f.bbox[3] - f.bbox[1] - 200.0).abs() < 1e-3
                && (f.bbox[2] - f.bbox[0] - 133.333).abs() < 1e-2
        );
    }

    #[test]
    fn horizon_rays_are_cut() {
        // Looking at the horizon: every ray is cut at 3× the height above ground.
        let k = Pinhole::from_hfov_deg(60.0, 400, 300);
        let r = c2w_from_yaw_pitch_roll_deg(0.0, 0.0, 0.0);
        let c = Vec3::new(0.0, 0.0, 50.0);
        let f = prior_plane_footprint(&c, &r, &k, 0.0, &FootprintSettings::default()).unwrap();
        assert!(
            f.bbox[3] <= 150.0 + 1e-9 && f.bbox[3] > 100.0,
            "{:?}",
            f.bbox
        );
        assert!(f.bbox[1] >= 0.0, "camera looks north: nothing behind it");
        // Camera below the ground: no footprint.
        assert!(prior_plane_footprint(
            &Vec3::new(0.0, 0.0, -1.0),
            &r,
            &k,
            0.0,
            &FootprintSettings::default()
        )
        .is_none());
    }
}
