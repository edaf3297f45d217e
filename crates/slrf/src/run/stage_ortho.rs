//! The orthophoto as tasks of a staged run. `run finish --ortho-bands B` writes every output
//! but the orthophoto and cuts its rows into at most B parts of about equal work
//! (`maps/ortho.json`); `run ortho RUN PART` colours one part from `dsm.tif`, `cameras.json`
//! and the scene's images (`maps/ortho_NNNNN.rgba`, its pixels, and `maps/ortho_NNNNN.json`);
//! `run ortho RUN` puts the parts together into `orthophoto.tif`, colouring in its own process
//! any part not there for the same DSM, cameras and settings, and records it in `report.json`.
//! A cell's colour depends only on the DSM and the views that can see it, so the parts are
//! the rows one pass colours and `orthophoto.tif` is the same bytes either way.

use super::RunRequest;
use crate::error::SlrfError;
use crate::maps::from_run::{
    named_cameras, read_dsm, read_georeferenced_cameras, read_run_report, write_run_report,
};
use crate::maps::ortho::OrthoPart;
use crate::maps::{
    colour_ortho_rows, ortho_cameras, ortho_outcome, ortho_task_rows, scene_images,
    write_orthophoto_parts, DsmMap, MapSettings, OrthoReport,
};
use geoff3d_io::atomic::write_atomic;
use serde::{Deserialize, Serialize};
use std::ops::Range;
use std::path::{Path, PathBuf};

pub const MAPS_DIR: &str = "maps";
pub const ORTHO_PLAN_FILE: &str = "ortho.json";
/// The start of the note a finish that left the orthophoto to tasks writes.
const PENDING_NOTE: &str = "orthophoto.tif left to";
/// The start of every note on the orthophoto (the assembly replaces them with its own).
const ORTHO_NOTES: &str = "orthophoto";

/// `maps/ortho.json`: the parts' rows and the key of what they are coloured from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrthoPlan {
    pub key: String,
    pub parts: Vec<Range<usize>>,
}

/// What a part task records beside its pixels.
#[derive(Serialize, Deserialize)]
struct PartRecord {
    key: String,
    part: usize,
    width: usize,
    coloured: OrthoPart,
}

fn maps_dir(out: &Path) -> PathBuf {
    out.join(MAPS_DIR)
}

fn plan_path(out: &Path) -> PathBuf {
    maps_dir(out).join(ORTHO_PLAN_FILE)
}

fn part_paths(out: &Path, p: usize) -> (PathBuf, PathBuf) {
    let dir = maps_dir(out);
    (
        dir.join(format!("ortho_{p:05}.rgba")),
        dir.join(format!("ortho_{p:05}.json")),
    )
}

/// FNV-1a 64 of what the orthophoto is coloured from besides the images: `dsm.tif`,
/// `cameras.json` and the resolution (the image memory changes only how its rows are loaded).
fn ortho_key(out: &Path, settings: &MapSettings) -> Result<String, SlrfError> {
    let read = |name: &str| {
        std::fs::read(out.join(name))
            .map_err(|e| SlrfError::Run(format!("{}: {e}", out.join(name).display())))
    };
    let resolution = serde_json::to_string(&settings.ortho_resolution).expect("serialises");
    let bytes = read("dsm.tif")?
        .into_iter()
        .chain(read("cameras.json")?)
        .chain(resolution.into_bytes());
    Ok(format!("{:016x}", geoff3d_core::hash::fnv1a64(bytes)))
}

fn map_settings(req: &RunRequest) -> Result<MapSettings, SlrfError> {
    req.settings.maps.ok_or_else(|| {
        SlrfError::Setting("the run makes no maps (--no-maps): there is no orthophoto".into())
    })
}

/// Cuts the orthophoto on `dsm` (already written, with cameras.json) into at most `tasks`
/// parts, writes `maps/ortho.json` and removes an orthophoto.tif of an earlier finish; the
/// returned note says what to run next.
pub fn plan(
    req: &RunRequest,
    dsm: &DsmMap,
    settings: &MapSettings,
    tasks: usize,
) -> Result<String, SlrfError> {
    let parts = ortho_task_rows(dsm, settings, tasks)?;
    let plan = OrthoPlan {
        key: ortho_key(req.out, settings)?,
        parts,
    };
    std::fs::create_dir_all(maps_dir(req.out)).map_err(|e| {
        SlrfError::Run(format!(
            "cannot create {}: {e}",
            maps_dir(req.out).display()
        ))
    })?;
    let text = serde_json::to_string_pretty(&plan).expect("serialises") + "\n";
    write_atomic(&plan_path(req.out), text.as_bytes())?;
    let _ = std::fs::remove_file(req.out.join("orthophoto.tif"));
    Ok(format!(
        "{PENDING_NOTE} {} tasks (maps/{ORTHO_PLAN_FILE}): `geoff3d run ortho {} PART…` for \
         parts 0 to {}, then `geoff3d run ortho {}`",
        plan.parts.len(),
        req.out.display(),
        plan.parts.len() - 1,
        req.out.display()
    ))
}

/// Removes the plan of an earlier finish that left the orthophoto to tasks (this one made it).
pub fn clear_plan(out: &Path) {
    let _ = std::fs::remove_file(plan_path(out));
}

/// The plan the finish wrote, if it is for the DSM, cameras and settings on disk now.
fn current_plan(req: &RunRequest, settings: &MapSettings) -> Result<OrthoPlan, SlrfError> {
    let path = plan_path(req.out);
    let plan: OrthoPlan = std::fs::read_to_string(&path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .ok_or_else(|| {
            SlrfError::Run(format!(
                "{}: no readable orthophoto plan; run `geoff3d run finish {} --ortho-bands B` first",
                path.display(),
                req.out.display()
            ))
        })?;
    if plan.key != ortho_key(req.out, settings)? {
        return Err(SlrfError::Run(format!(
            "{}: made for another dsm.tif or cameras.json; run `geoff3d run finish {} \
             --ortho-bands B` again",
            path.display(),
            req.out.display()
        )));
    }
    Ok(plan)
}

/// What `colour_part` did.
#[derive(Clone, Debug, PartialEq)]
pub enum PartTask {
    Coloured {
        rows: Range<usize>,
        views: usize,
    },
    /// Already coloured for this DSM, these cameras and settings.
    Kept,
}

/// Part `p`'s record and pixels, when coloured for `plan`.
fn part_done(out: &Path, p: usize, plan: &OrthoPlan) -> Option<OrthoPart> {
    let (pixels_path, record_path) = part_paths(out, p);
    let record: PartRecord =
        serde_json::from_str(&std::fs::read_to_string(record_path).ok()?).ok()?;
    let rows = &plan.parts[p];
    if record.key != plan.key || record.part != p || record.coloured.rows != *rows {
        return None;
    }
    let bytes = std::fs::read(pixels_path).ok()?;
    if bytes.len() != 4 * record.width * rows.len() {
        return None;
    }
    let mut coloured = record.coloured;
    coloured.pixels = bytes
        .chunks_exact(4)
        .map(|c| [c[0], c[1], c[2], c[3]])
        .collect();
    Some(coloured)
}

/// What colouring reads from the run directory.
struct Inputs {
    dsm: DsmMap,
    cameras: geoff3d_io::cameras_json::CamerasJson,
    origin: geoff3d_core::Geodetic,
}

fn inputs(out: &Path) -> Result<Inputs, SlrfError> {
    let report = read_run_report(out)?;
    let dsm = read_dsm(out, &report)?;
    let (cameras, origin) = read_georeferenced_cameras(out, "an orthophoto")?;
    Ok(Inputs {
        dsm,
        cameras,
        origin,
    })
}

fn colour(
    req: &RunRequest,
    inputs: &Inputs,
    settings: &MapSettings,
    rows: Range<usize>,
) -> Result<OrthoPart, SlrfError> {
    let named = named_cameras(&inputs.cameras);
    let geometry = ortho_cameras(&named);
    let load = scene_images(req.scene, &named);
    colour_ortho_rows(&inputs.dsm, inputs.origin, &geometry, &load, settings, rows)
}

/// Colours part `p` of a finished run's orthophoto; a part already coloured is kept.
pub fn colour_part(req: &RunRequest, p: usize) -> Result<PartTask, SlrfError> {
    let settings = map_settings(req)?;
    let plan = current_plan(req, &settings)?;
    let Some(rows) = plan.parts.get(p).cloned() else {
        return Err(SlrfError::Setting(format!(
            "orthophoto part {p}: the run has parts 0 to {}",
            plan.parts.len().saturating_sub(1)
        )));
    };
    if part_done(req.out, p, &plan).is_some() {
        return Ok(PartTask::Kept);
    }
    let inputs = inputs(req.out)?;
    let part = colour(req, &inputs, &settings, rows.clone())?;
    let views = part.used.len();
    write_part(req.out, &plan, p, &part)?;
    Ok(PartTask::Coloured { rows, views })
}

/// Writes part `p`'s pixels, then its record: a part is done when its record is there and its
/// pixels match it.
fn write_part(out: &Path, plan: &OrthoPlan, p: usize, part: &OrthoPart) -> Result<(), SlrfError> {
    let (pixels_path, record_path) = part_paths(out, p);
    let bytes: Vec<u8> = part.pixels.iter().flatten().copied().collect();
    write_atomic(&pixels_path, &bytes)?;
    let record = PartRecord {
        key: plan.key.clone(),
        part: p,
        width: bytes.len() / 4 / part.rows.len().max(1),
        coloured: part.clone(),
    };
    let text = serde_json::to_string_pretty(&record).expect("serialises") + "\n";
    Ok(write_atomic(&record_path, text.as_bytes())?)
}

/// What `assemble` made: the orthophoto's report (none when it could not be made, a note
/// says why), the parts taken from tasks and the notes added to report.json.
pub struct Assembled {
    pub ortho: Option<OrthoReport>,
    pub from_tasks: usize,
    pub parts: usize,
    pub notes: Vec<String>,
}

/// Puts the parts together into `orthophoto.tif` (colouring any part not done) and records it
/// in `report.json` and `report.html`.
pub fn assemble(req: &RunRequest) -> Result<Assembled, SlrfError> {
    let t0 = std::time::Instant::now();
    let settings = map_settings(req)?;
    let plan = current_plan(req, &settings)?;
    let inputs = inputs(req.out)?;
    let named = named_cameras(&inputs.cameras);
    let geometry = ortho_cameras(&named);
    let mut parts = Vec::with_capacity(plan.parts.len());
    let mut from_tasks = 0;
    for (p, rows) in plan.parts.iter().enumerate() {
        match part_done(req.out, p, &plan) {
            Some(part) => {
                from_tasks += 1;
                parts.push(part);
            }
            None => {
                // Kept like a task's, so that putting the parts together again reads it.
                let part = colour(req, &inputs, &settings, rows.clone())?;
                write_part(req.out, &plan, p, &part)?;
                parts.push(part);
            }
        }
    }
    let made = write_orthophoto_parts(req.out, &inputs.dsm, &settings, parts);
    let mut notes = Vec::new();
    let ortho = ortho_outcome(made, &geometry, &settings, plan.parts.len(), &mut notes);
    notes.push(format!(
        "orthophoto coloured in {} parts ({from_tasks} by `geoff3d run ortho` tasks)",
        plan.parts.len()
    ));
    record_in_report(req, ortho.as_ref(), &notes, t0.elapsed().as_secs_f64())?;
    Ok(Assembled {
        ortho,
        from_tasks,
        parts: plan.parts.len(),
        notes,
    })
}

/// Records the orthophoto in `report.json` (outputs, files, notes, timing) and writes
/// `report.html` again from it.
fn record_in_report(
    req: &RunRequest,
    ortho: Option<&OrthoReport>,
    notes: &[String],
    seconds: f64,
) -> Result<(), SlrfError> {
    let mut report = read_run_report(req.out)?;
    report["outputs"]["ortho"] = serde_json::to_value(ortho).expect("serialises");
    if let (Some(o), Some(files)) = (ortho, report["outputs"]["files"].as_array_mut()) {
        if !files.iter().any(|f| f == &o.file) {
            // Before report.html, as the finish lists the maps.
            let html = crate::report_html::REPORT_HTML;
            let at = files.iter().position(|f| f == html).unwrap_or(files.len());
            files.insert(at, o.file.clone().into());
        }
    }
    if let Some(all) = report["notes"].as_array_mut() {
        // The finish's note that the orthophoto is pending, or an earlier assembly's notes.
        all.retain(|n| !n.as_str().is_some_and(|n| n.starts_with(ORTHO_NOTES)));
        all.extend(notes.iter().map(|n| n.clone().into()));
    }
    report["timings_s"]["orthophoto"] = seconds.into();
    write_run_report(req.out, &report)?;
    crate::report_html::write_report_html(req.out, Some(req.scene))?;
    Ok(())
}
