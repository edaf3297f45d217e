//! Ground truth of a scene directory: the GT cameras of `cams/` and the GT points, either a
//! cloud file (`gt_points.ply`, `.laz` or `.las`) or the `depth/` maps unprojected with the GT
//! cameras at the working resolution.

use crate::error::{EvalError, Result};
use crate::pose_metrics::NamedPose;
use crate::sample::{sample_indices, stream};
use geoff3d_core::camera::working_size;
use geoff3d_core::{Pinhole, Se3};
use geoff3d_io::cams::read_cam;
use geoff3d_io::depth::{read_depth, resize_nearest};
use geoff3d_io::natural::{natural_cmp, stem};
use geoff3d_io::IoError;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Working resolution of the networks: longest side 518, sides multiples of 14.
pub const WORKING_MAX_SIDE: u32 = 518;
pub const WORKING_PATCH: u32 = 14;

/// A GT camera with what is needed to unproject its depth map.
#[derive(Clone, Debug)]
pub struct GtView {
    pub name: String,
    pub c2w: Se3,
    /// Intrinsics at the camera file's resolution (width/height 0 when the file has no size).
    pub k: Pinhole,
    pub depth_path: Option<PathBuf>,
}

#[derive(Clone, Debug)]
pub struct GtScene {
    pub cameras: Vec<NamedPose>,
    pub points: Vec<[f64; 3]>,
    /// Where the GT points came from and what was assumed.
    pub notes: Vec<String>,
}

fn list_dir(dir: &Path) -> Result<Vec<PathBuf>> {
    let rd = std::fs::read_dir(dir).map_err(|e| IoError::io(dir, e))?;
    let mut out = Vec::new();
    for entry in rd {
        out.push(entry.map_err(|e| IoError::io(dir, e))?.path());
    }
    Ok(out)
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// The GT cameras of `scene/cams/*.txt`, named by stem, in natural order, with their depth
/// map (`scene/depth/<stem>.exr` or `.npy`) when there is one.
pub fn read_gt_views(scene: &Path) -> Result<Vec<GtView>> {
    let cams_dir = scene.join("cams");
    if !cams_dir.is_dir() {
        return Err(EvalError::Input(format!(
            "scene {}: no cams/ directory with the GT cameras",
            scene.display()
        )));
    }
    let mut files: Vec<PathBuf> = list_dir(&cams_dir)?
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("txt")))
        .collect();
    files.sort_by(|a, b| natural_cmp(&file_name(a), &file_name(b)));
    let depth_dir = scene.join("depth");
    let views = files
        .par_iter()
        .map(|f| {
            let cam = read_cam(f)?;
            let name = stem(&file_name(f)).to_string();
            let depth_path = ["exr", "npy"]
                .iter()
                .map(|ext| depth_dir.join(format!("{name}.{ext}")))
                .find(|p| p.is_file());
            Ok(GtView {
                name,
                c2w: cam.c2w,
                k: cam.k,
                depth_path,
            })
        })
        .collect::<Result<Vec<GtView>>>()?;
    Ok(views)
}

/// World points of one depth map: resized (nearest) to the working resolution of its camera,
/// K scaled per axis, pixels unprojected through their centres.
pub fn unproject_view(view: &GtView, depth_path: &Path) -> Result<Vec<[f64; 3]>> {
    let depth = read_depth(depth_path)?;
    // A camera file without a size line is taken to be at the depth map's resolution.
    let k = if view.k.width == 0 || view.k.height == 0 {
        Pinhole {
            width: depth.width,
            height: depth.height,
            ..view.k
        }
    } else {
        view.k
    };
    if depth.width == 0 || depth.height == 0 {
        return Err(IoError::format(depth_path, "depth map is empty").into());
    }
    let (w, h) = working_size(k.width, k.height, WORKING_MAX_SIDE, WORKING_PATCH);
    let depth = resize_nearest(&depth, w, h);
    let k = k.resized(w, h);
    let mut out = Vec::new();
    for v in 0..h {
        for u in 0..w {
            let z = depth.get(u, v);
            if z > 0.0 {
                out.push(view.c2w.apply(&k.unproject_pixel(u, v, z as f64)).into());
            }
        }
    }
    Ok(out)
}

/// GT points from depth maps: each frame i keeps at most ⌈1.5·max/n⌉ random valid pixels
/// (stream `GT_FRAME_BASE + i`), so the union is a little over `max` before the metric's own
/// sub-sampling.
pub fn gt_points_from_depth(
    views: &[GtView],
    max_points: usize,
    seed: u64,
) -> Result<Vec<[f64; 3]>> {
    let with_depth: Vec<(usize, &GtView, &Path)> = views
        .iter()
        .enumerate()
        .filter_map(|(i, v)| v.depth_path.as_deref().map(|p| (i, v, p)))
        .collect();
    if with_depth.is_empty() {
        return Ok(Vec::new());
    }
    let per_frame = (1.5 * max_points as f64 / with_depth.len() as f64).ceil() as usize;
    let parts = with_depth
        .par_iter()
        .map(|&(i, v, p)| {
            let pts = unproject_view(v, p)?;
            let keep = sample_indices(pts.len(), per_frame, seed, stream::GT_FRAME_BASE + i as u64);
            Ok(keep.into_iter().map(|j| pts[j]).collect::<Vec<_>>())
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(parts.concat())
}

/// Read a cloud by extension (`.ply`, `.las`, `.laz`).
pub fn read_cloud(path: &Path) -> Result<geoff3d_io::ply::PointCloud> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    Ok(match ext.as_deref() {
        Some("ply") => geoff3d_io::ply::read_ply(path)?,
        Some("las") | Some("laz") => geoff3d_io::las::read_las(path)?,
        _ => {
            return Err(IoError::format(
                path,
                "unknown point-cloud format (expected .ply, .las or .laz)",
            )
            .into())
        }
    })
}

/// Cameras and points of a GT scene directory.
pub fn load_gt_scene(scene: &Path, max_points: usize, seed: u64) -> Result<GtScene> {
    let views = read_gt_views(scene)?;
    let cameras = views
        .iter()
        .map(|v| NamedPose {
            name: v.name.clone(),
            c2w: v.c2w,
        })
        .collect();
    let mut notes = Vec::new();
    let cloud_file = ["gt_points.ply", "gt_points.laz", "gt_points.las"]
        .iter()
        .map(|n| scene.join(n))
        .find(|p| p.is_file());
    let points = if let Some(path) = cloud_file {
        notes.push(format!("GT points from {}", file_name(&path)));
        read_cloud(&path)?.points
    } else {
        let n = views.iter().filter(|v| v.depth_path.is_some()).count();
        if n == 0 {
            return Err(EvalError::Input(format!(
                "scene {}: no gt_points.ply/.laz/.las and no depth/ maps matching cams/",
                scene.display()
            )));
        }
        notes.push(format!(
            "GT points unprojected from {n} depth maps at the working resolution"
        ));
        gt_points_from_depth(&views, max_points, seed)?
    };
    Ok(GtScene {
        cameras,
        points,
        notes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use geoff3d_core::predictor::Map2;
    use geoff3d_core::Vec3;
    use geoff3d_io::cams::write_cam;
    use geoff3d_io::npy::write_npy;

    #[test]
    fn flat_ground_unprojects_to_its_plane_at_working_resolution() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("cams")).unwrap();
        std::fs::create_dir_all(dir.path().join("depth")).unwrap();
        // Nadir camera 50 m above z = 0, 1036×784 → working 518×392 → 518×392 (multiples of 14).
        let c2w = Se3::new(
            geoff3d_core::rotation::c2w_from_yaw_pitch_roll_deg(0.0, -90.0, 0.0),
            Vec3::new(5.0, 6.0, 50.0),
        );
        let k = Pinhole::new(800.0, 800.0, 518.0, 392.0, 1036, 784);
        write_cam(&dir.path().join("cams/0002.txt"), &c2w, &k).unwrap();
        write_npy(
            &dir.path().join("depth/0002.npy"),
            &Map2 {
                width: 1036,
                height: 784,
                data: vec![50.0; 1036 * 784],
            },
        )
        .unwrap();
        let views = read_gt_views(dir.path()).unwrap();
        assert_eq!(views[0].name, "0002");
        let pts = unproject_view(&views[0], views[0].depth_path.as_deref().unwrap()).unwrap();
        assert_eq!(pts.len(), 518 * 392);
        assert!(pts.iter().all(|p| p[2].abs() < 1e-9));
        // Pixel (0, 0) at working resolution: centre (0.5, 0.5), K halved.
        let kw = k.resized(518, 392);
        let expect = c2w.apply(&kw.unproject_pixel(0, 0, 50.0));
        assert!((Vec3::from(pts[0]) - expect).norm() < 1e-9);
        let gt = load_gt_scene(dir.path(), 1000, 0).unwrap();
        assert_eq!(gt.points.len(), 1500);
        assert_eq!(gt.cameras.len(), 1);
        assert!(load_gt_scene(&dir.path().join("missing"), 10, 0).is_err());
    }
}
