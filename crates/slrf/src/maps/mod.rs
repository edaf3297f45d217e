//! The maps of a georeferenced run: the DSM (`dsm.tif`), as a Cloud-Optimized GeoTIFF in the
//! survey's UTM zone (the zone of `points.laz`).
//!
//! The cloud is converted to UTM point by point (f64), so the grid is the map's own, not the
//! local ENU frame turned by the meridian convergence. The default resolution is twice the
//! median ground sample distance of the working-resolution images the depth maps were
//! predicted at (and never finer than two fusion voxels, one point each): finer cells would be
//! mostly empty.

pub mod dsm;
pub mod grid;
pub mod gsd;
pub mod holes;

use crate::error::SlrfError;
use geoff3d_core::utm::UtmZone;
use geoff3d_core::{Geodetic, Pinhole, Se3};
use geoff3d_io::cog::{write_cog, GeoGrid, Pixels, Raster};
use geoff3d_io::ply::PointCloud;
use geoff3d_io::scene::AltitudeKind;
use grid::MapGrid;
use holes::HoleFill;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Enclosed DSM holes up to this many cells are interpolated (16 × 16 cells; 2.6 m² at 10 cm).
pub const DEFAULT_MAX_HOLE_CELLS: usize = 256;

/// How the maps are made.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapSettings {
    /// DSM cell size in metres; `None`: twice the median GSD.
    pub dsm_resolution: Option<f64>,
    pub max_hole_cells: usize,
}

impl Default for MapSettings {
    fn default() -> Self {
        Self {
            dsm_resolution: None,
            max_hole_cells: DEFAULT_MAX_HOLE_CELLS,
        }
    }
}

/// What the maps are made from: a finished run's fused cloud (local ENU about `origin`) and
/// cameras (working resolution).
pub struct MapInputs<'a> {
    pub cloud: &'a PointCloud,
    pub cameras: &'a [(Se3, Pinhole)],
    pub origin: Geodetic,
    /// The fusion voxel (m).
    pub voxel: f64,
    /// What the heights are measured from (the scene's altitude reference), for the report.
    pub heights: &'a str,
}

/// What `dsm.tif` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DsmReport {
    pub file: String,
    pub epsg: u32,
    pub resolution_m: f64,
    /// Median GSD of the working-resolution images (m), when a camera looks down.
    pub gsd_m: Option<f64>,
    pub width: usize,
    pub height: usize,
    /// West and north edges (UTM easting, northing, m).
    pub west: f64,
    pub north: f64,
    /// Cells with a fused point, and how the holes were filled.
    pub cells_with_points: usize,
    pub fill: HoleFill,
    pub nodata: f32,
    pub overviews: usize,
    pub bytes: u64,
    /// What the heights are measured from.
    pub heights: String,
}

/// What the heights of a scene's maps are measured from, from its views' altitude sources
/// (the same for every view, or the maps' datum is unknown).
pub fn height_reference(kinds: impl Iterator<Item = Option<AltitudeKind>>) -> String {
    let mut kinds = kinds.peekable();
    let first = kinds.peek().copied().flatten();
    let same = kinds.all(|k| k == first);
    match (same, first) {
        (true, Some(AltitudeKind::Ellipsoidal)) => "WGS 84 ellipsoidal height (m)".into(),
        (true, Some(AltitudeKind::Amsl)) => {
            "height above mean sea level (orthometric, on the source's geoid) (m)".into()
        }
        (true, Some(AltitudeKind::Barometric)) => {
            "barometric altitude of the drone (nominal take-off height plus climb), not a \
             geodetic height (m)"
                .into()
        }
        (true, Some(AltitudeKind::Unknown)) => {
            "EXIF GPS altitude: nominally above sea level, vertical datum not stated (m)".into()
        }
        (true, Some(AltitudeKind::Local)) => {
            "the scene origin's height (scene.json, datum not stated there) plus the local up \
             axis (m)"
                .into()
        }
        _ => "unknown: the views' altitude sources differ or are not recorded".into(),
    }
}

/// The cell size: the user's, else 2 × the median GSD but at least one fusion voxel, rounded up
/// to the millimetre.
pub fn dsm_resolution(
    inputs: &MapInputs,
    settings: &MapSettings,
) -> Result<(f64, Option<f64>), SlrfError> {
    let z: Vec<f64> = inputs.cloud.points.iter().map(|p| p[2]).collect();
    let ground = geoff3d_core::stats::median(&z);
    let gsd = ground.and_then(|g| gsd::median_gsd(inputs.cameras, g));
    let cell = match (settings.dsm_resolution, gsd) {
        (Some(r), _) if r.is_finite() && r > 0.0 => r,
        (Some(r), _) => {
            return Err(SlrfError::Setting(format!(
                "DSM resolution {r} m must be a positive number of metres"
            )))
        }
        (None, Some(g)) => ((2.0 * g).max(inputs.voxel) * 1000.0).ceil() / 1000.0,
        (None, None) => {
            return Err(SlrfError::Setting(
                "no camera looks down at the surface, so the DSM resolution cannot come from \
                 the GSD: give --dsm-resolution"
                    .into(),
            ))
        }
    };
    Ok((cell, gsd))
}

/// Write `dsm.tif` into `out_dir`.
pub fn write_dsm(
    out_dir: &Path,
    inputs: &MapInputs,
    settings: &MapSettings,
) -> Result<DsmReport, SlrfError> {
    if inputs.cloud.is_empty() {
        return Err(SlrfError::Run("the fused cloud is empty: no DSM".into()));
    }
    let (cell, gsd) = dsm_resolution(inputs, settings)?;
    let zone = UtmZone::for_position(inputs.origin.lat, inputs.origin.lon);
    let utm = geoff3d_io::las::enu_to_utm(&inputs.cloud.points, inputs.origin, zone);
    let grid = MapGrid::covering(&utm, cell)?;
    let (values, fill) = dsm::surface(&utm, &grid, settings.max_hole_cells);
    let cells_with_points =
        values.iter().filter(|&&v| v != dsm::NODATA).count() - fill.cells_filled;
    let file = "dsm.tif";
    let summary = write_cog(
        &out_dir.join(file),
        &GeoGrid {
            epsg: zone.epsg(),
            west: grid.west,
            north: grid.north,
            cell,
        },
        Raster {
            width: grid.width,
            height: grid.height,
            pixels: Pixels::Float32 {
                values,
                nodata: dsm::NODATA,
            },
        },
    )?;
    Ok(DsmReport {
        file: file.into(),
        epsg: zone.epsg(),
        resolution_m: cell,
        gsd_m: gsd,
        width: grid.width,
        height: grid.height,
        west: grid.west,
        north: grid.north,
        cells_with_points,
        fill,
        nodata: dsm::NODATA,
        overviews: summary.levels.len() - 1,
        bytes: summary.bytes,
        heights: inputs.heights.to_string(),
    })
}
