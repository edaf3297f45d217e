//! Reading a scene directory into a [`Scene`]. See `scene.rs` for the layout and the order of
//! precedence of the prior sources.

use crate::altitude_check::{check_altitudes, takeoff_height, AltitudeSample};
use crate::cams::read_cam;
use crate::error::{IoError, Result};
use crate::image_meta::{read_image_size, read_jpeg_meta, ImageMeta};
use crate::natural::{natural_cmp, stem};
use crate::priors_csv::{read_priors_csv, PriorRow};
use crate::scene::{AltitudeKind, Frame, IntrinsicsSource, Scene, SceneKind, SceneMeta, View};
use geoff3d_core::rotation::c2w_from_yaw_pitch_roll_deg;
use geoff3d_core::{EnuFrame, Geodetic, Pinhole, Vec3};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// Image files smaller than this on either side are excluded (the networks need at least a few
/// 14-pixel patches per side).
pub const MIN_IMAGE_SIDE: u32 = 32;

const IMAGE_EXTENSIONS: [&str; 7] = ["jpg", "jpeg", "png", "bmp", "tif", "tiff", "webp"];

/// Which altitude the position priors use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum AltitudeFrom {
    /// The GNSS altitude as written (EXIF, XMP, priors.csv).
    #[default]
    Gnss,
    /// Take-off height (GNSS − relative altitude at the start of the flight) + the relative
    /// altitude of each view: immune to GNSS altitude drift.
    Relative,
}

/// Options of [`load_scene_with`].
#[derive(Clone, Debug, Default)]
pub struct LoadOptions {
    /// Geodetic origin of the local ENU frame; default: `scene.json`'s, else the first usable
    /// view's position (in acquisition order).
    pub origin: Option<Geodetic>,
    pub altitude_from: AltitudeFrom,
}

/// Read a scene (directory, or a `priors.csv` file) with default options.
pub fn load_scene(path: &Path) -> Result<Scene> {
    load_scene_with(path, &LoadOptions::default(), &|_, _| {})
}

fn is_image(p: &Path) -> bool {
    p.is_file()
        && !p
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.starts_with('.'))
        && p.extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

fn is_jpeg(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg"))
}

fn list_images(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| IoError::io(dir, e))? {
        let p = entry.map_err(|e| IoError::io(dir, e))?.path();
        if is_image(&p) {
            out.push(p);
        }
    }
    Ok(out)
}

/// Read a scene, calling `progress(done, total)` while image headers are scanned.
pub fn load_scene_with(
    path: &Path,
    opts: &LoadOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Scene> {
    if !path.exists() {
        return Err(IoError::scene(path, "does not exist"));
    }
    // Layout.
    let (root, csv_path) = if path.is_file() {
        if path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e.eq_ignore_ascii_case("csv"))
        {
            (
                path.parent().unwrap_or(Path::new(".")).to_path_buf(),
                Some(path.to_path_buf()),
            )
        } else {
            return Err(IoError::scene(
                path,
                "is a file; expected a scene directory or a priors.csv",
            ));
        }
    } else {
        let csv = path.join("priors.csv");
        (path.to_path_buf(), csv.is_file().then_some(csv))
    };
    let images_dir = if root.join("images").is_dir() {
        root.join("images")
    } else {
        root.clone()
    };
    let image_files = if path.is_dir() {
        list_images(&images_dir)?
    } else {
        Vec::new()
    };
    let kind = if root.join("images").is_dir() {
        SceneKind::Benchmark
    } else if !image_files.is_empty() {
        SceneKind::JpegFolder
    } else if csv_path.is_some() {
        SceneKind::PriorsOnly
    } else {
        return Err(IoError::scene(
            &root,
            "no images (jpg, png, tif, …) in the folder or in its images/ subfolder, and no priors.csv",
        ));
    };
    let mut notes = Vec::new();

    // scene.json
    let meta_path = root.join("scene.json");
    let meta: SceneMeta = if meta_path.is_file() {
        let text = std::fs::read_to_string(&meta_path).map_err(|e| IoError::io(&meta_path, e))?;
        serde_json::from_str(&text)
            .map_err(|e| IoError::format(&meta_path, format!("invalid scene.json: {e}")))?
    } else {
        SceneMeta::default()
    };
    if let Some(o) = meta.origin {
        if !o.is_valid() {
            return Err(IoError::format(
                &meta_path,
                format!("origin {o:?} is not a valid geodetic position"),
            ));
        }
    }

    // Names: refuse ambiguous ones (cams/ and depth/ are matched by stem).
    let mut by_stem: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for p in &image_files {
        let name = p
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default()
            .to_string();
        by_stem
            .entry(stem(&name).to_ascii_lowercase())
            .or_default()
            .push(name);
    }
    let clashes: Vec<String> = by_stem
        .values()
        .filter(|v| v.len() > 1)
        .map(|v| v.join(" / "))
        .collect();
    if !clashes.is_empty() {
        return Err(IoError::scene(
            &images_dir,
            format!(
                "duplicate image names (same name up to extension or case): {}",
                clashes.join(", ")
            ),
        ));
    }
    let mut image_files = image_files;
    image_files.sort_by(|a, b| natural_cmp(&file_name(a), &file_name(b)));

    // Image headers and metadata, in parallel (results kept in order).
    let total = image_files.len();
    let done = AtomicUsize::new(0);
    let metas: Vec<std::result::Result<ImageMeta, String>> = image_files
        .par_iter()
        .map(|p| {
            let r = if is_jpeg(p) {
                read_jpeg_meta(p).map_err(|e| format!("cannot read image: {e}"))
            } else {
                read_image_size(p)
                    .map_err(|e| format!("cannot read image: {e}"))
                    .map(|(w, h)| ImageMeta {
                        width: w,
                        height: h,
                        position: None,
                        altitude_kind: None,
                        altitude_basis: None,
                        height_above_ground: None,
                        height_above_ground_tag: None,
                        make: None,
                        rotation: None,
                        intrinsics: None,
                        capture_time: None,
                        problems: Vec::new(),
                    })
            };
            progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
            r
        })
        .collect();

    // priors.csv
    let table = match &csv_path {
        Some(p) => {
            let t = read_priors_csv(p)?;
            if !t.ignored_columns.is_empty() {
                notes.push(format!(
                    "{}: ignored columns {}",
                    p.display(),
                    t.ignored_columns.join(", ")
                ));
            }
            Some(t)
        }
        None => None,
    };
    let mut csv_rows: BTreeMap<String, PriorRow> = table
        .map(|t| t.rows.into_iter().map(|r| (r.name.clone(), r)).collect())
        .unwrap_or_default();

    // Views: one per image, then priors-only rows.
    let mut views: Vec<View> = Vec::new();
    let mut image_metas: Vec<Option<ImageMeta>> = Vec::new();
    for (p, m) in image_files.iter().zip(metas) {
        let mut v = View::new(file_name(p));
        v.image_path = Some(p.clone());
        match m {
            Ok(meta) => {
                v.width = meta.width;
                v.height = meta.height;
                v.capture_time = meta.capture_time.clone();
                v.problems.extend(meta.problems.iter().cloned());
                image_metas.push(Some(meta));
            }
            Err(reason) => {
                v.exclude(reason);
                image_metas.push(None);
            }
        }
        views.push(v);
    }
    let has_images = !image_files.is_empty();
    let mut orphan_rows: Vec<PriorRow> = Vec::new();
    {
        let names: std::collections::BTreeSet<&str> =
            views.iter().map(|v| v.name.as_str()).collect();
        let orphans: Vec<String> = csv_rows
            .keys()
            .filter(|n| !names.contains(n.as_str()))
            .cloned()
            .collect();
        for n in orphans {
            orphan_rows.push(csv_rows.remove(&n).expect("key listed above"));
        }
    }
    orphan_rows.sort_by(|a, b| natural_cmp(&a.name, &b.name));
    for row in orphan_rows {
        let mut v = View::new(row.name.clone());
        if has_images {
            v.exclude(format!(
                "listed in priors.csv (line {}) but there is no such image file",
                row.line
            ));
        }
        views.push(v);
        image_metas.push(None);
        csv_rows.insert(row.name.clone(), row);
    }
    if !has_images {
        // Plan-only scene: natural order of the table's names.
        let mut order: Vec<usize> = (0..views.len()).collect();
        order.sort_by(|&a, &b| natural_cmp(&views[a].name, &views[b].name));
        views = order.iter().map(|&i| views[i].clone()).collect();
        image_metas = order.iter().map(|_| None).collect();
    }

    // cams/ and depth/
    let cams_dir = root.join("cams");
    let depth_dir = root.join("depth");
    let has_cams = cams_dir.is_dir();
    let mut cams_found = 0usize;
    let mut cam_k: Vec<Option<Pinhole>> = vec![None; views.len()];
    for (i, v) in views.iter_mut().enumerate() {
        let s = stem(&v.name).to_string();
        if has_cams {
            let cp = cams_dir.join(format!("{s}.txt"));
            if cp.is_file() {
                cams_found += 1;
                match read_cam(&cp) {
                    Ok(cam) => {
                        v.gt_c2w = Some(cam.c2w);
                        let (w, h) = match cam.size {
                            Some((h, w)) => (w, h),
                            None => (v.width, v.height),
                        };
                        if w > 0 && h > 0 {
                            cam_k[i] =
                                Some(Pinhole::new(cam.k.fx, cam.k.fy, cam.k.cx, cam.k.cy, w, h));
                        } else {
                            v.problems.push(format!(
                                "{}: no size line and no image to give the intrinsics a size",
                                cp.display()
                            ));
                        }
                    }
                    Err(e) => v.exclude(format!("bad camera file: {e}")),
                }
            } else {
                v.problems.push(format!("no cams/{s}.txt"));
            }
        }
        for ext in ["exr", "npy", "EXR", "NPY"] {
            let dp = depth_dir.join(format!("{s}.{ext}"));
            if dp.is_file() {
                v.depth_path = Some(dp);
                break;
            }
        }
    }

    // Frame.
    let csv_local = csv_rows.values().any(|r| r.x.is_some());
    let frame = if has_cams && cams_found > 0 {
        match meta.origin.or(opts.origin) {
            Some(origin) => Frame::Enu { origin },
            None => {
                notes.push(
                    "cams/ without a geodetic origin in scene.json: local metric Z-up frame".into(),
                );
                Frame::Local
            }
        }
    } else if let Some(origin) = opts.origin.or(meta.origin) {
        Frame::Enu { origin }
    } else if csv_local {
        Frame::Local
    } else {
        // First usable geodetic position in acquisition order.
        let first = views.iter().zip(&image_metas).find_map(|(v, m)| {
            if !v.is_used() {
                return None;
            }
            let row = csv_rows.get(&v.name).filter(|r| r.invalid.is_none());
            match row.and_then(|r| Some(Geodetic::new(r.lat?, r.lon?, r.alt?))) {
                Some(g) => Some((v.name.clone(), g)),
                None => m
                    .as_ref()
                    .and_then(|m| m.position)
                    .map(|g| (v.name.clone(), g)),
            }
        });
        match first {
            Some((name, g)) => {
                notes.push(format!("origin of the local ENU frame: position of {name}"));
                Frame::Enu { origin: g }
            }
            None => Frame::Local,
        }
    };
    let enu = frame.origin().map(EnuFrame::new);

    // Priors per view.
    for (i, v) in views.iter_mut().enumerate() {
        let meta_i = image_metas[i].as_ref();
        let row = csv_rows.get(&v.name);
        if let Some(reason) = row.and_then(|r| r.invalid.clone()) {
            v.exclude(reason);
        }
        // Size: the real image wins; priors.csv, then the cams size line, otherwise.
        let csv_size = row.and_then(|r| Some((r.width? as u32, r.height? as u32)));
        if v.image_path.is_none() {
            if let Some((w, h)) = csv_size.or_else(|| cam_k[i].map(|k| (k.width, k.height))) {
                v.width = w;
                v.height = h;
            }
        }
        v.height_above_ground = row
            .and_then(|r| r.rel_alt)
            .or_else(|| meta_i.and_then(|m| m.height_above_ground));
        // Translation.
        let csv_geo = row.and_then(|r| Some(Geodetic::new(r.lat?, r.lon?, r.alt?)));
        let csv_xyz = row.and_then(|r| Some(Vec3::new(r.x?, r.y?, r.z?)));
        if let Some(p) = csv_xyz {
            v.translation_prior = Some(p);
            v.altitude_kind = Some(AltitudeKind::Local);
        } else if let Some(g) = csv_geo {
            v.geodetic = Some(g);
            v.altitude_kind = Some(AltitudeKind::Ellipsoidal);
        } else if let Some(g) = meta_i.and_then(|m| m.position) {
            v.geodetic = Some(g);
            v.altitude_kind = meta_i.and_then(|m| m.altitude_kind);
        } else if let Some(c) = v.gt_c2w {
            v.translation_prior = Some(c.t);
            v.altitude_kind = Some(AltitudeKind::Local);
        }
        if v.geodetic.is_some() && enu.is_none() {
            v.exclude("position is geodetic but the scene frame is local (cams/ without an origin in scene.json)");
        }
        // Rotation.
        let csv_rot = row.and_then(|r| {
            Some(c2w_from_yaw_pitch_roll_deg(
                r.yaw?,
                r.pitch?,
                r.roll.unwrap_or(0.0),
            ))
        });
        v.rotation_prior = csv_rot
            .or_else(|| {
                if enu.is_some() {
                    meta_i.and_then(|m| m.rotation.map(|(r, _)| r))
                } else {
                    None
                }
            })
            .or_else(|| v.gt_c2w.map(|c| c.r));
        // Intrinsics.
        let (w, h) = (v.width, v.height);
        let csv_k = row.and_then(|r| {
            let fx = r.fx?;
            let (kw, kh) = csv_size.unwrap_or((w, h));
            if kw == 0 || kh == 0 {
                return None;
            }
            Some(Pinhole::new(
                fx,
                r.fy.unwrap_or(fx),
                r.cx.unwrap_or(0.5 * kw as f64),
                r.cy.unwrap_or(0.5 * kh as f64),
                kw,
                kh,
            ))
        });
        let scaled = |k: Pinhole| {
            if w > 0 && h > 0 && (k.width, k.height) != (w, h) {
                k.resized(w, h)
            } else {
                k
            }
        };
        if let Some(k) = csv_k {
            if k.is_valid() {
                v.intrinsics = Some(scaled(k));
                v.intrinsics_source = IntrinsicsSource::PriorsCsv;
            } else {
                v.exclude(format!("priors.csv: invalid intrinsics {k:?}"));
            }
        } else if let Some(k) = cam_k[i] {
            v.intrinsics = Some(scaled(k));
            v.intrinsics_source = IntrinsicsSource::CamsFile;
        } else if let Some((k, src)) = meta_i.and_then(|m| m.intrinsics) {
            v.intrinsics = Some(k);
            v.intrinsics_source = src;
        }
        // Usability.
        if v.width == 0 || v.height == 0 {
            v.exclude("image size unknown (no image file; give width and height in priors.csv)");
        } else if v.width < MIN_IMAGE_SIDE || v.height < MIN_IMAGE_SIDE {
            v.exclude(format!(
                "image is {}×{} px, smaller than the minimum {MIN_IMAGE_SIDE} px per side",
                v.width, v.height
            ));
        }
    }
    let warnings = settle_altitudes(&root, &mut views, opts.altitude_from, &mut notes)?;
    if let Some(f) = &enu {
        for v in views.iter_mut() {
            if let Some(g) = v.geodetic {
                v.translation_prior = Some(f.geodetic_to_enu(&g));
            }
        }
    }
    for v in views.iter_mut() {
        if v.translation_prior.is_none() {
            v.exclude("no position prior (no GPS in EXIF/XMP, no priors.csv row, no cams/ file)");
        }
    }
    notes.extend(altitude_notes(&views, &image_metas));
    if has_cams && cams_found == 0 {
        notes.push(format!(
            "{} holds no camera file matching an image",
            cams_dir.display()
        ));
    }
    Ok(Scene {
        root,
        kind,
        frame,
        meta,
        views,
        notes,
        warnings,
    })
}

/// Check the geodetic altitudes of the used views (acquisition order) and, with
/// [`AltitudeFrom::Relative`], replace them by take-off height + relative altitude.
fn settle_altitudes(
    root: &Path,
    views: &mut [View],
    from: AltitudeFrom,
    notes: &mut Vec<String>,
) -> Result<Vec<String>> {
    let geodetic: Vec<usize> = (0..views.len())
        .filter(|&i| views[i].is_used() && views[i].geodetic.is_some())
        .collect();
    let Some(first) = geodetic
        .first()
        .map(|&i| views[i].geodetic.expect("filtered"))
    else {
        if from == AltitudeFrom::Relative {
            notes.push("--altitude-from relative: no geodetic positions, nothing changed".into());
        }
        return Ok(Vec::new());
    };
    // Horizontal positions about the first view (metres; the checks only need local geometry).
    let local = EnuFrame::new(first);
    let samples: Vec<AltitudeSample> = geodetic
        .iter()
        .map(|&i| {
            let g = views[i].geodetic.expect("filtered");
            let p = local.geodetic_to_enu(&Geodetic::new(g.lat, g.lon, first.h));
            AltitudeSample {
                name: views[i].name.clone(),
                xy: [p.x, p.y],
                altitude: g.h,
                relative: views[i].height_above_ground,
            }
        })
        .collect();
    let findings = check_altitudes(&samples);
    if from == AltitudeFrom::Gnss {
        return Ok(findings.warnings);
    }
    let Some(takeoff) = takeoff_height(&samples) else {
        return Err(IoError::scene(
            root,
            "--altitude-from relative: no image has a relative (above take-off) altitude",
        ));
    };
    let mut missing = 0;
    for &i in &geodetic {
        let v = &mut views[i];
        match v.height_above_ground {
            Some(rel) => {
                let g = v.geodetic.expect("filtered");
                v.geodetic = Some(Geodetic::new(g.lat, g.lon, takeoff + rel));
            }
            None => {
                missing += 1;
                v.exclude("--altitude-from relative: the image has no relative altitude");
            }
        }
    }
    notes.push(format!(
        "--altitude-from relative: altitudes are take-off height {takeoff:.2} m (median of the first views' GNSS − relative altitude) + relative altitude{}",
        if missing > 0 { format!("; {missing} views without a relative altitude excluded") } else { String::new() }
    ));
    for w in findings.warnings {
        notes.push(format!("corrected by --altitude-from relative: {w}"));
    }
    Ok(Vec::new())
}

/// One note per altitude convention and per above-ground tag found in the images.
fn altitude_notes(views: &[View], metas: &[Option<ImageMeta>]) -> Vec<String> {
    let mut basis: BTreeMap<String, usize> = BTreeMap::new();
    let mut agl: BTreeMap<String, usize> = BTreeMap::new();
    for (v, m) in views.iter().zip(metas) {
        let Some(m) = m.as_ref().filter(|_| v.is_used()) else {
            continue;
        };
        if let Some(b) = &m.altitude_basis {
            *basis.entry(b.clone()).or_default() += 1;
        }
        if let Some(t) = &m.height_above_ground_tag {
            *agl.entry(t.clone()).or_default() += 1;
        }
    }
    let mut out: Vec<String> = basis
        .into_iter()
        .map(|(b, n)| format!("altitude of {n} views: {b}"))
        .collect();
    out.extend(
        agl.into_iter()
            .map(|(t, n)| format!("height above ground of {n} views from XMP {t}")),
    );
    out
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .and_then(|n| n.to_str())
        .unwrap_or_default()
        .to_string()
}
