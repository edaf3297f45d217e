//! The output files of a run (DESIGN.md): `points.ply`, `points.laz` and `points.copc.laz`
//! (UTM, georeferenced scenes only), `cameras.json`, the COLMAP text model `sparse/0/`,
//! `plan.json`; then the maps.

use super::infer::{ChunkOutcome, ChunkStatus};
use super::run_cloud::RunCloud;
use super::stage_fuse::BandFiles;
use super::store::ChunkStore;
use super::RunRequest;
use crate::error::SlrfError;
use crate::maps::heights::{las_wkt, Heights};
use crate::maps::UtmCloud;
use geoff3d_core::rng::{choose_sorted, rng_for, Stage};
use geoff3d_core::utm::UtmZone;
use geoff3d_core::Geodetic;
use geoff3d_core::{Pinhole, Se3, Sim3};
use geoff3d_io::cameras_json::{write_cameras_json, CameraRecord, CamerasJson};
use geoff3d_io::colmap::{write_colmap_text, ColmapCamera, ColmapImage, ColmapModel, ColmapPoint};
use geoff3d_io::laz_parts::{write_laz, write_laz_from_parts};
use geoff3d_io::ply::{write_ply, write_ply_from_parts, CoordPrecision, PointCloud};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What was written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Written {
    pub files: Vec<String>,
    pub cameras: usize,
    /// EPSG code of `points.laz`, when written.
    pub laz_epsg: Option<u32>,
    pub colmap_points: usize,
    /// What the heights of the georeferenced outputs are measured from.
    #[serde(default)]
    pub heights: Option<crate::maps::heights::HeightsReport>,
    /// `points.copc.laz`, when written.
    #[serde(default)]
    pub copc: Option<crate::maps::copc::CopcReport>,
    /// `dsm.tif`, when written.
    #[serde(default)]
    pub dsm: Option<crate::maps::DsmReport>,
    /// `orthophoto.tif`, when written.
    #[serde(default)]
    pub ortho: Option<crate::maps::OrthoReport>,
    /// The points of each tile row of `points.ply`, in order: the runs the cloud was converted
    /// to UTM in (and `points.laz` coded in), so that `geoff3d export` converts it as the run did.
    #[serde(default)]
    pub point_rows: Vec<usize>,
}

/// One camera per used view, from the chunk where it is core, in scene order.
pub fn final_cameras(
    req: &RunRequest,
    outcomes: &[ChunkOutcome],
    store: &ChunkStore,
    transforms: &[Sim3],
) -> Result<Vec<(String, Se3, Pinhole, usize)>, SlrfError> {
    let mut by_view: Vec<Option<(Se3, Pinhole, usize)>> = vec![None; req.scene.views.len()];
    for (k, c) in req.plan.chunks.iter().enumerate() {
        if outcomes[k].status == ChunkStatus::Failed {
            continue;
        }
        let cameras = store.cameras(k).map_err(SlrfError::Run)?;
        for (pos, i) in c.all_views().into_iter().enumerate() {
            if c.core_views.contains(&i) {
                let (c2w, intrinsics) = &cameras[pos];
                by_view[i] = Some((transforms[k].apply_pose(c2w), *intrinsics, c.id));
            }
        }
    }
    Ok(by_view
        .into_iter()
        .enumerate()
        .filter_map(|(i, x)| x.map(|(p, k, c)| (req.scene.views[i].name.clone(), p, k, c)))
        .collect())
}

fn colmap_model(
    cams: &[(String, Se3, Pinhole, usize)],
    cloud: &RunCloud,
    req: &RunRequest,
) -> Result<ColmapModel, SlrfError> {
    let mut cameras: Vec<ColmapCamera> = Vec::new();
    let mut images = Vec::with_capacity(cams.len());
    for (n, (name, c2w, k, _)) in cams.iter().enumerate() {
        let same = |c: &ColmapCamera| {
            (c.width, c.height, c.fx, c.fy, c.cx, c.cy)
                == (k.width, k.height, k.fx, k.fy, k.cx, k.cy)
        };
        let camera_id = match cameras.iter().find(|c| same(c)) {
            Some(c) => c.id,
            None => {
                let id = cameras.len() as u32 + 1;
                cameras.push(ColmapCamera {
                    id,
                    width: k.width,
                    height: k.height,
                    fx: k.fx,
                    fy: k.fy,
                    cx: k.cx,
                    cy: k.cy,
                });
                id
            }
        };
        images.push(ColmapImage {
            id: n as u32 + 1,
            camera_id,
            name: name.clone(),
            c2w: *c2w,
        });
    }
    let mut rng = rng_for(req.settings.seed, Stage::Fusion, 1);
    let keep = choose_sorted(&mut rng, cloud.len(), req.settings.colmap_max_points);
    // Only these points are read when the cloud is still on disk.
    let kept = cloud.at(&keep)?;
    let colors = kept.colors.as_ref();
    let points = (0..kept.len())
        .map(|i| ColmapPoint {
            xyz: kept.points[i],
            rgb: colors.map_or([128, 128, 128], |c| c[i]),
            error: 0.0,
        })
        .collect();
    Ok(ColmapModel {
        cameras,
        images,
        points,
    })
}

/// How a georeferenced run codes `points.laz`: its origin, the origin's UTM zone, and the
/// LAS offsets (the origin's UTM coordinates to the metre, known before any point is fused,
/// so each fusion band codes its part alone).
pub struct LazCoding {
    pub origin: Geodetic,
    pub zone: UtmZone,
    pub offsets: [f64; 3],
}

impl LazCoding {
    /// A cloud (local ENU about the origin) in the zone, converted in its rows' batches.
    pub fn to_utm(&self, cloud: &PointCloud, rows: &[usize]) -> Vec<[f64; 3]> {
        geoff3d_io::las::enu_to_utm(&cloud.points, self.origin, self.zone, rows)
    }
}

/// The coding of `points.laz` for a georeferenced run; `None` for a local one.
pub fn laz_coding(req: &RunRequest) -> Option<LazCoding> {
    let origin = req.scene.frame.origin()?;
    let zone = UtmZone::for_position(origin.lat, origin.lon);
    Some(LazCoding {
        origin,
        zone,
        offsets: geoff3d_io::laz_parts::offsets_at(origin, zone),
    })
}

/// The run's fused cloud, as the point files are written from it.
pub struct FusedCloud<'a> {
    pub cloud: &'a RunCloud,
    /// The points of each tile row holding any, in order (`Fused::rows`).
    pub rows: &'a [usize],
    /// The fusion bands' files, when the cloud is theirs one after the other (no cap).
    pub bands: Option<&'a BandFiles>,
}

/// `points.laz` of a georeferenced run, put together from the bands' parts when each has
/// one coded as this run codes it, else coded here: the same bytes. Returns the cloud in UTM
/// when it was converted for it.
fn write_points_laz(
    path: &Path,
    fused: &FusedCloud,
    coding: &LazCoding,
    heights: &Heights,
    notes: &mut Vec<String>,
) -> Result<Option<Vec<[f64; 3]>>, SlrfError> {
    let wkt = las_wkt(coding.zone, heights.vertical);
    let parts = fused.bands.and_then(|b| b.laz.as_ref()).filter(|parts| {
        let points: u64 = parts.iter().map(|(_, p)| p.points()).sum();
        points == fused.cloud.len() as u64 && parts.iter().all(|(_, p)| p.offsets == coding.offsets)
    });
    if let Some(parts) = parts {
        match write_laz_from_parts(path, parts, &wkt) {
            Ok(()) => {
                notes.push(format!(
                    "points.laz put together from the {} fusion bands' parts",
                    parts.len()
                ));
                return Ok(None);
            }
            // A part changed or lost since its band was fused: the cloud is here, so the
            // file is coded from it (the same bytes) and the reason kept.
            Err(e) => notes.push(format!(
                "points.laz coded here, its bands' parts could not be put together: {e}"
            )),
        }
    }
    let cloud = fused.cloud.whole()?;
    let utm = coding.to_utm(cloud, fused.rows);
    let colors = cloud.colors.as_deref();
    write_laz(path, &utm, colors, coding.offsets, fused.rows, &wkt)?;
    Ok(Some(utm))
}

/// `points.ply`: the bands' clouds one after the other when the run has them, else written
/// from the cloud (the same bytes). Returns a note on how it was written.
fn write_points_ply(path: &Path, fused: &FusedCloud) -> Result<Option<String>, SlrfError> {
    let mut note = None;
    if let Some(b) = fused.bands {
        match write_ply_from_parts(path, &b.ply) {
            Ok(_) => {
                return Ok(Some(format!(
                    "points.ply put together from the {} fusion bands' clouds",
                    b.ply.len()
                )))
            }
            Err(e) => {
                note = Some(format!(
                    "points.ply written here, its bands' clouds could not be put together: {e}"
                ))
            }
        }
    }
    write_ply(path, fused.cloud.whole()?, CoordPrecision::Float)?;
    Ok(note)
}

pub fn write_outputs(
    req: &RunRequest,
    outcomes: &[ChunkOutcome],
    store: &ChunkStore,
    transforms: &[Sim3],
    fused: &FusedCloud,
    heights: &Heights,
    notes: &mut Vec<String>,
) -> Result<Exported, SlrfError> {
    let out = req.out;
    let cloud = fused.cloud;
    let mut files = Vec::new();
    // The PLY (mostly encoding and disk bandwidth) is written on its own thread while the
    // LAZ is compressed here; both only read the cloud.
    // The UTM coordinates are kept for the DSM, which grids the same points.
    let coding = laz_coding(req);
    let mut laz_notes = Vec::new();
    let (ply, laz) = std::thread::scope(|scope| {
        let ply = scope.spawn(|| write_points_ply(&out.join("points.ply"), fused));
        let laz = match &coding {
            Some(coding) if !cloud.is_empty() => {
                let path = out.join("points.laz");
                write_points_laz(&path, fused, coding, heights, &mut laz_notes).map(Some)
            }
            _ => Ok(None),
        };
        (
            ply.join().unwrap_or_else(|e| std::panic::resume_unwind(e)),
            laz,
        )
    });
    notes.extend(ply?);
    files.push("points.ply".to_string());
    let laz = laz?;
    notes.extend(laz_notes);
    let mut laz_epsg = None;
    match (&coding, &laz) {
        (Some(c), Some(_)) => {
            laz_epsg = Some(c.zone.epsg());
            files.push("points.laz".into());
        }
        (Some(_), None) => notes.push("points.laz not written: the fused cloud is empty".into()),
        (None, _) => notes
            .push("points.laz not written: the scene frame is local (no geodetic origin)".into()),
    }
    let cams = final_cameras(req, outcomes, store, transforms)?;
    let records = cams
        .iter()
        .map(|(n, p, k, c)| CameraRecord::new(n.clone(), p, k, Some(*c)))
        .collect();
    write_cameras_json(
        &out.join("cameras.json"),
        &CamerasJson {
            frame: req.scene.frame,
            cameras: records,
        },
    )?;
    files.push("cameras.json".into());
    let model = colmap_model(&cams, cloud, req)?;
    let mut colmap_points = 0;
    // COLMAP cannot represent some names (whitespace): say so instead of losing the run.
    match model.problem() {
        Some(p) => notes.push(format!("sparse/0 not written: {p}")),
        None => {
            write_colmap_text(&out.join("sparse").join("0"), &model)?;
            colmap_points = model.points.len();
            files.push("sparse/0".into());
        }
    }
    let plan_path = out.join("plan.json");
    let text = serde_json::to_string_pretty(req.plan).expect("plan serialises") + "\n";
    geoff3d_io::atomic::write_atomic(&plan_path, text.as_bytes())?;
    files.push("plan.json".into());
    let written = Written {
        files,
        cameras: cams.len(),
        laz_epsg,
        colmap_points,
        heights: req
            .scene
            .frame
            .origin()
            .map(|_| crate::maps::heights::HeightsReport::from(heights)),
        copc: None,
        dsm: None,
        ortho: None,
        point_rows: fused.rows.to_vec(),
    };
    Ok(Exported {
        written,
        cameras: cams,
        utm: laz.flatten(),
    })
}

/// What the export wrote, with what the maps reuse: the written cameras and the cloud in UTM.
pub struct Exported {
    pub written: Written,
    pub cameras: Vec<FinalCamera>,
    /// The fused cloud in the origin's UTM zone, as written to points.laz, when it was
    /// converted for it (not when the file was put together from the bands' parts).
    pub utm: Option<Vec<[f64; 3]>>,
}

/// A written camera: view name, camera-to-world pose, intrinsics, the chunk it is core in.
pub type FinalCamera = (String, Se3, Pinhole, usize);

/// The maps a run wrote and the seconds each took.
#[derive(Default)]
pub struct MapsWritten {
    pub dsm: Option<crate::maps::DsmReport>,
    pub ortho: Option<crate::maps::OrthoReport>,
    pub dsm_s: f64,
    pub ortho_s: f64,
}

/// What the heights of the run's outputs are, from its used views' altitude sources.
pub fn run_heights(req: &RunRequest) -> Heights {
    crate::maps::height_reference(
        req.scene
            .views
            .iter()
            .filter(|v| v.excluded.is_none())
            .map(|v| v.altitude_kind),
    )
}

/// `points.copc.laz` of a georeferenced run, put together from the COPC part tasks' files when
/// the cloud is the fusion bands' and they are all there, else written from the cloud in UTM
/// (`utm`: as written to points.laz; converted and kept here when not at hand): the same
/// bytes. One that cannot be written is a note: `geoff3d export copc` can make it again.
pub fn write_copc(
    req: &RunRequest,
    fused: &FusedCloud,
    utm: &mut Option<Vec<[f64; 3]>>,
    heights: &Heights,
    notes: &mut Vec<String>,
) -> Option<crate::maps::copc::CopcReport> {
    let cloud = fused.cloud;
    let coding = laz_coding(req)?;
    if !req.settings.copc || cloud.is_empty() {
        return None;
    }
    if fused.bands.is_some() {
        match super::stage_copc::assemble(req, heights) {
            Ok(r) => {
                notes.push(format!(
                    "points.copc.laz put together from its {} parts (`geoff3d run copc`)",
                    r.parts
                ));
                return Some(r.report);
            }
            Err(super::stage_copc::NoParts::NotWanted(_)) => {}
            Err(super::stage_copc::NoParts::Unusable(why)) => notes.push(format!(
                "points.copc.laz coded here, its parts could not be put together: {why}"
            )),
        }
    }
    // Converted as points.laz converts it (in its rows), and kept for the DSM.
    let written = cloud.whole().and_then(|whole| {
        let utm = match utm {
            Some(utm) => utm,
            None => utm.insert(coding.to_utm(whole, fused.rows)),
        };
        crate::maps::copc::write_point_copc(req.out, whole, Some(utm), coding.origin, heights)
    });
    match written {
        Ok(r) => Some(r),
        Err(e) => {
            notes.push(format!("points.copc.laz not written: {e}"));
            None
        }
    }
}

/// The maps of a georeferenced run with maps enabled. A map that cannot be made is a note,
/// not a failed run: the cloud and cameras are already on disk, and `geoff3d export` can make
/// it again with other settings.
pub fn write_maps(
    req: &RunRequest,
    cams: &[FinalCamera],
    fused: &FusedCloud,
    utm: Option<Vec<[f64; 3]>>,
    voxel: f64,
    heights: &Heights,
    notes: &mut Vec<String>,
) -> MapsWritten {
    // A plan of an earlier finish is for outputs this one replaces.
    super::stage_ortho::clear_plan(req.out);
    let Some(settings) = req.settings.maps else {
        return MapsWritten::default();
    };
    let Some(origin) = req.scene.frame.origin() else {
        notes.push("maps not written: the scene frame is local (no geodetic origin)".into());
        return MapsWritten::default();
    };
    let t0 = std::time::Instant::now();
    let cameras: Vec<(Se3, Pinhole)> = cams.iter().map(|(_, p, k, _)| (*p, *k)).collect();
    // The UTM points as points.laz has them: converted already, else the bands' bucketed
    // files (not held whole), else converted here in the same rows.
    let buckets = fused.bands.and_then(|b| b.buckets.as_ref());
    let utm = match (utm, buckets, laz_coding(req)) {
        (Some(utm), _, _) => UtmCloud::Points(utm),
        (None, Some(b), _) => UtmCloud::Bucketed {
            files: &b.files,
            extent: b.extent,
        },
        (None, None, Some(coding)) => match fused.cloud.whole() {
            Ok(whole) => UtmCloud::Points(coding.to_utm(whole, fused.rows)),
            Err(e) => {
                notes.push(format!("dsm.tif not written: {e}"));
                return MapsWritten::default();
            }
        },
        (None, None, None) => UtmCloud::Convert,
    };
    let inputs = crate::maps::MapInputs {
        cloud: fused.cloud,
        utm,
        cameras: &cameras,
        origin,
        voxel,
        heights,
    };
    let dsm = match crate::maps::write_dsm(req.out, inputs, &settings) {
        Ok(d) => d,
        Err(e) => {
            notes.push(format!("dsm.tif not written: {e}"));
            return MapsWritten::default();
        }
    };
    let dsm_s = t0.elapsed().as_secs_f64();
    let t0 = std::time::Instant::now();
    if let Some(tasks) = req.ortho_tasks {
        match super::stage_ortho::plan(req, &dsm, &settings, tasks) {
            Ok(next) => notes.push(next),
            Err(e) => notes.push(format!("orthophoto.tif not written: {e}")),
        }
        return MapsWritten {
            dsm: Some(dsm.report),
            ortho: None,
            dsm_s,
            ortho_s: t0.elapsed().as_secs_f64(),
        };
    }
    let named: Vec<(&str, Se3, Pinhole)> = cams
        .iter()
        .map(|(n, p, k, _)| (n.as_str(), *p, *k))
        .collect();
    let ortho = crate::maps::write_orthophoto_from_scene(
        req.out, &dsm, origin, req.scene, &named, &settings, notes,
    );
    MapsWritten {
        dsm: Some(dsm.report),
        ortho,
        dsm_s,
        ortho_s: t0.elapsed().as_secs_f64(),
    }
}
