//! The orthophoto's inputs read back from a finished run's directory: the DSM (`dsm.tif`, with
//! its record in `report.json`) and the cameras (`cameras.json`), for an orthophoto made after
//! the run (`geoff3d export ortho`, the band tasks of a staged run). `dsm.tif` holds the DSM's
//! 32-bit values and `cameras.json` the cameras' numbers exactly, so an orthophoto made from
//! them is the one the run makes.

use super::grid::MapGrid;
use super::{DsmMap, DsmReport};
use crate::error::SlrfError;
use geoff3d_core::utm::UtmZone;
use geoff3d_core::{Geodetic, Pinhole, Se3};
use geoff3d_io::cameras_json::{read_cameras_json, CamerasJson};
use geoff3d_io::cog::{read_geotiff, Pixels};
use std::path::Path;

/// `report.json` of a finished run.
pub fn read_run_report(dir: &Path) -> Result<serde_json::Value, SlrfError> {
    let path = dir.join("report.json");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| SlrfError::Run(format!("{}: not a finished run ({e})", path.display())))?;
    serde_json::from_str(&text)
        .map_err(|e| SlrfError::Run(format!("{}: not JSON ({e})", path.display())))
}

/// Writes `report` as the run's `report.json` (atomic).
pub fn write_run_report(dir: &Path, report: &serde_json::Value) -> Result<(), SlrfError> {
    let text = serde_json::to_string_pretty(report).expect("a JSON value serialises") + "\n";
    Ok(geoff3d_io::atomic::write_atomic(
        &dir.join("report.json"),
        text.as_bytes(),
    )?)
}

/// The run's `dsm.tif` with its record in `report`.
pub fn read_dsm(dir: &Path, report: &serde_json::Value) -> Result<DsmMap, SlrfError> {
    let path = dir.join("dsm.tif");
    if !path.exists() {
        return Err(SlrfError::Run(format!(
            "{}: no DSM; make it first with `geoff3d export dsm {}`",
            path.display(),
            dir.display()
        )));
    }
    let record: DsmReport =
        serde_json::from_value(report["outputs"]["dsm"].clone()).map_err(|e| {
            SlrfError::Run(format!(
                "{}: no outputs.dsm record for dsm.tif: {e}",
                dir.join("report.json").display()
            ))
        })?;
    let (grid, raster) = read_geotiff(&path)?;
    let Pixels::Float32 { values, .. } = raster.pixels else {
        return Err(SlrfError::Run(format!(
            "{}: not a Float32 DSM",
            path.display()
        )));
    };
    let zone = UtmZone::from_epsg(grid.epsg).ok_or_else(|| {
        SlrfError::Run(format!(
            "{}: EPSG:{} is not a UTM zone",
            path.display(),
            grid.epsg
        ))
    })?;
    Ok(DsmMap {
        grid: MapGrid {
            west: grid.west,
            north: grid.north,
            cell: grid.cell,
            width: raster.width,
            height: raster.height,
        },
        zone,
        values,
        report: record,
    })
}

/// The run's `cameras.json` and its geodetic origin; `what` needs one (named in the error).
pub fn read_georeferenced_cameras(
    dir: &Path,
    what: &str,
) -> Result<(CamerasJson, Geodetic), SlrfError> {
    let path = dir.join("cameras.json");
    let cams = read_cameras_json(&path)?;
    let Some(origin) = cams.frame.origin() else {
        return Err(SlrfError::Run(format!(
            "{}: the run's frame is local (no geodetic origin): {what} needs a georeferenced scene",
            path.display()
        )));
    };
    Ok((cams, origin))
}

/// The cameras of `cams` as the orthophoto takes them: view name, pose, intrinsics.
pub fn named_cameras(cams: &CamerasJson) -> Vec<(&str, Se3, Pinhole)> {
    cams.cameras
        .iter()
        .map(|c| (c.name.as_str(), c.pose(), c.pinhole()))
        .collect()
}
