//! A scene directory as training data: every view with a camera file (`cams/`), a depth map
//! (`depth/`) and an image (`images/`), and the covisibility of every pair of views.

use crate::error::{Result, TrainError};
use geoff3d_core::{Pinhole, Se3, Vec3};
use geoff3d_io::cams::read_cam;
use geoff3d_io::depth::{read_depth, resize_nearest};
use std::path::{Path, PathBuf};

/// Long side of the depth maps the covisibility is computed on (cheap, and plenty to tell
/// 25 % overlap from 90 %).
const COVISIBILITY_SIDE: u32 = 32;
/// Relative depth agreement for a reprojected point to count as seen by the other view.
const DEPTH_AGREEMENT: f64 = 0.05;

/// One view of a training scene.
#[derive(Debug, Clone)]
pub struct SceneView {
    pub name: String,
    pub image: PathBuf,
    pub depth: PathBuf,
    /// Camera-to-world, OpenCV axes.
    pub c2w: Se3,
    /// Intrinsics at the image's own size, pixel centres at +0.5.
    pub k: Pinhole,
}

/// A scene's usable views and their covisibility.
#[derive(Debug, Clone)]
pub struct TrainingScene {
    pub dir: PathBuf,
    pub views: Vec<SceneView>,
    /// Synthetic data (exact geometry): selects the normal and gradient losses and exempts the
    /// scene from the top-5 % exclusion. From `scene.json` (`"simulated": true`).
    pub synthetic: bool,
    /// covisibility[i·n + j]: the share of view i's valid pixels that view j sees at the same
    /// depth, averaged with the share of j's pixels that i sees.
    pub covisibility: Vec<f32>,
    /// Views left out, with the reason.
    pub excluded: Vec<(String, String)>,
}

fn find_with_extension(dir: &Path, stem: &str, extensions: &[&str]) -> Option<PathBuf> {
    extensions
        .iter()
        .map(|e| dir.join(format!("{stem}.{e}")))
        .find(|p| p.is_file())
}

fn scene_is_synthetic(dir: &Path) -> Result<bool> {
    let path = dir.join("scene.json");
    if !path.is_file() {
        return Ok(false);
    }
    let text = std::fs::read_to_string(&path).map_err(|e| TrainError::Data {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    let json: serde_json::Value = serde_json::from_str(&text).map_err(|e| TrainError::Data {
        path: path.clone(),
        reason: format!("not JSON: {e}"),
    })?;
    Ok(json
        .get("simulated")
        .and_then(|v| v.as_bool())
        .unwrap_or(false))
}

impl TrainingScene {
    /// Reads `dir`: views in natural name order of `cams/`; a view without its image or depth
    /// map is excluded (and listed), a malformed file is an error naming it.
    pub fn load(dir: &Path) -> Result<Self> {
        let cams = dir.join("cams");
        let entries = std::fs::read_dir(&cams).map_err(|e| TrainError::Data {
            path: cams.clone(),
            reason: format!("cannot list camera files: {e}"),
        })?;
        let mut stems: Vec<String> = entries
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "txt"))
            .filter_map(|p| p.file_stem().map(|s| s.to_string_lossy().to_string()))
            .collect();
        stems.sort_by(|a, b| geoff3d_io::natural::natural_cmp(a, b));
        let mut views = Vec::new();
        let mut excluded = Vec::new();
        for stem in stems {
            let Some(image) = find_with_extension(
                &dir.join("images"),
                &stem,
                &["png", "jpg", "jpeg", "JPG", "JPEG", "PNG"],
            ) else {
                excluded.push((stem, "no image in images/".to_string()));
                continue;
            };
            let Some(depth) = find_with_extension(&dir.join("depth"), &stem, &["npy", "exr"])
            else {
                excluded.push((stem, "no depth map in depth/".to_string()));
                continue;
            };
            let cam_path = cams.join(format!("{stem}.txt"));
            let cam = read_cam(&cam_path)?;
            let (width, height) =
                image::image_dimensions(&image).map_err(|e| TrainError::Data {
                    path: image.clone(),
                    reason: format!("cannot read the image size: {e}"),
                })?;
            let mut k = cam.k;
            if k.width == 0 || k.height == 0 {
                k.width = width;
                k.height = height;
            } else if (k.width, k.height) != (width, height) {
                k = k.resized(width, height);
            }
            views.push(SceneView {
                name: stem,
                image,
                depth,
                c2w: cam.c2w,
                k,
            });
        }
        if views.len() < 2 {
            return Err(TrainError::Data {
                path: dir.to_path_buf(),
                reason: format!(
                    "{} usable views (a view needs cams/, images/ and depth/); training needs at least 2",
                    views.len()
                ),
            });
        }
        let covisibility = covisibility(&views)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            views,
            synthetic: scene_is_synthetic(dir)?,
            covisibility,
            excluded,
        })
    }

    pub fn covisibility(&self, i: usize, j: usize) -> f32 {
        self.covisibility[i * self.views.len() + j]
    }
}

/// World points of a low-resolution depth map's valid pixels, with the map and its camera.
struct CoarseView {
    points: Vec<Vec3>,
    depth: geoff3d_core::predictor::Map2,
    k: Pinhole,
    w2c: Se3,
}

fn coarse(view: &SceneView) -> Result<CoarseView> {
    let full = read_depth(&view.depth)?;
    let scale = COVISIBILITY_SIDE as f64 / full.width.max(full.height) as f64;
    let (w, h) = (
        ((full.width as f64 * scale).round() as u32).max(1),
        ((full.height as f64 * scale).round() as u32).max(1),
    );
    let depth = resize_nearest(&full, w, h);
    let k = view.k.resized(w, h);
    let mut points = Vec::new();
    for v in 0..h {
        for u in 0..w {
            let z = depth.data[(v * w + u) as usize] as f64;
            if z > 0.0 && z.is_finite() {
                points.push(view.c2w.apply(&k.unproject_pixel(u, v, z)));
            }
        }
    }
    Ok(CoarseView {
        points,
        depth,
        k,
        w2c: view.c2w.inverse(),
    })
}

/// Share of `a`'s points that `b` sees at a consistent depth.
fn seen_share(a: &CoarseView, b: &CoarseView) -> f32 {
    if a.points.is_empty() {
        return 0.0;
    }
    let seen = a
        .points
        .iter()
        .filter(|p| {
            let c = b.w2c.apply(p);
            let Some((x, y)) = b.k.project(&c) else {
                return false;
            };
            if x < 0.0 || y < 0.0 {
                return false;
            }
            let (u, v) = (x.floor() as u32, y.floor() as u32);
            if u >= b.depth.width || v >= b.depth.height {
                return false;
            }
            let z = b.depth.data[(v * b.depth.width + u) as usize] as f64;
            z > 0.0 && (c.z - z).abs() <= DEPTH_AGREEMENT * z
        })
        .count();
    seen as f32 / a.points.len() as f32
}

fn covisibility(views: &[SceneView]) -> Result<Vec<f32>> {
    use rayon::prelude::*;
    let coarse: Vec<CoarseView> = views.par_iter().map(coarse).collect::<Result<_>>()?;
    let n = views.len();
    let shares: Vec<f32> = (0..n * n)
        .into_par_iter()
        .map(|ij| {
            let (i, j) = (ij / n, ij % n);
            if i == j {
                1.0
            } else {
                seen_share(&coarse[i], &coarse[j])
            }
        })
        .collect();
    let mut out = vec![0f32; n * n];
    for i in 0..n {
        for j in 0..n {
            out[i * n + j] = 0.5 * (shares[i * n + j] + shares[j * n + i]);
        }
    }
    Ok(out)
}
