//! The maps of a georeferenced run: the DSM (`dsm.tif`) and the true orthophoto
//! (`orthophoto.tif`, [`ortho`]), as Cloud-Optimized GeoTIFFs in the survey's UTM zone (the
//! zone of `points.laz`).
//!
//! The cloud is converted to UTM point by point (f64), so the grid is the map's own, not the
//! local ENU frame turned by the meridian convergence. The default resolution is twice the
//! median ground sample distance of the working-resolution images the depth maps were
//! predicted at (and never finer than two fusion voxels, one point each): finer cells would be
//! mostly empty.

pub mod copc;
pub mod dsm;
pub mod footprint_index;
pub mod from_run;
pub mod grid;
pub mod gsd;
pub mod heights;
pub mod holes;
pub mod local_frame;
pub mod ortho;

use crate::error::SlrfError;
use geoff3d_core::utm::UtmZone;
use geoff3d_core::{Geodetic, Pinhole, Se3};
use geoff3d_io::cog::{write_cog, GeoGrid, Pixels, Raster};
use geoff3d_io::ply::PointCloud;
use grid::MapGrid;
pub use heights::{height_reference, Heights, VerticalCrs};
use holes::HoleFill;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Enclosed DSM holes up to this many cells are interpolated (16 × 16 cells; 2.6 m² at 10 cm).
pub const DEFAULT_MAX_HOLE_CELLS: usize = 256;

/// How the maps are made.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapSettings {
    /// DSM cell size in metres; `None`: twice the median GSD.
    pub dsm_resolution: Option<f64>,
    pub max_hole_cells: usize,
    /// Orthophoto cell size in metres; `None`: the median GSD (at most the DSM's cell).
    #[serde(default)]
    pub ortho_resolution: Option<f64>,
    /// Bytes of images the orthophoto holds at once: its rows are coloured in bands whose
    /// views' images fit.
    #[serde(default = "default_ortho_image_memory")]
    pub ortho_image_memory: u64,
}

fn default_ortho_image_memory() -> u64 {
    DEFAULT_ORTHO_IMAGE_MEMORY
}

impl Default for MapSettings {
    fn default() -> Self {
        Self {
            dsm_resolution: None,
            max_hole_cells: DEFAULT_MAX_HOLE_CELLS,
            ortho_resolution: None,
            ortho_image_memory: DEFAULT_ORTHO_IMAGE_MEMORY,
        }
    }
}

/// The fused cloud's positions as the maps read them: held in memory, or read from a run's
/// files only as far as they are needed.
pub trait FusedPoints: Sync {
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The points at `keep` (ascending indices below [`FusedPoints::len`]).
    fn points_at(&self, keep: &[usize]) -> Result<Vec<[f64; 3]>, SlrfError>;
    /// Every point, in order.
    fn all_points(&self) -> Result<&[[f64; 3]], SlrfError>;
}

impl FusedPoints for PointCloud {
    fn len(&self) -> usize {
        self.points.len()
    }
    fn points_at(&self, keep: &[usize]) -> Result<Vec<[f64; 3]>, SlrfError> {
        Ok(keep.iter().map(|&i| self.points[i]).collect())
    }
    fn all_points(&self) -> Result<&[[f64; 3]], SlrfError> {
        Ok(&self.points)
    }
}

/// What the maps are made from: a finished run's fused cloud (local ENU about `origin`) and
/// cameras (working resolution).
pub struct MapInputs<'a> {
    pub cloud: &'a dyn FusedPoints,
    /// The cloud in the origin's UTM zone (as written to points.laz), where it is at hand.
    pub utm: UtmCloud<'a>,
    pub cameras: &'a [(Se3, Pinhole)],
    pub origin: Geodetic,
    /// The fusion voxel (m).
    pub voxel: f64,
    /// What the heights are measured from (the scene's altitude reference), for the report.
    pub heights: &'a Heights,
}

/// The fused cloud in the origin's UTM zone, as the maps get it.
pub enum UtmCloud<'a> {
    /// Not at hand: converted from the cloud (in one run of points).
    Convert,
    /// Converted (as written to points.laz); dropped once the DSM is made.
    Points(Vec<[f64; 3]>),
    /// As the run converted it, in the fusion bands' bucketed files (every point once, in any
    /// order), with its extent: read one file at a time, not held whole.
    Bucketed {
        files: &'a [PathBuf],
        extent: [[f64; 3]; 2],
    },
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
    /// The vertical CRS recorded in the GeoTIFF keys (EPSG code), when known.
    #[serde(default)]
    pub vertical_epsg: Option<u16>,
}

/// The cell size: the user's, else 2 × the median GSD but at least one fusion voxel, rounded up
/// to the millimetre.
pub fn dsm_resolution(
    inputs: &MapInputs,
    settings: &MapSettings,
) -> Result<(f64, Option<f64>), SlrfError> {
    // The median of an even subsample (at most ~1M points): the ground plane for the GSD
    // needs no more, and sorting a whole 100M-point cloud would cost seconds.
    let stride = (inputs.cloud.len() / (1 << 20)).max(1);
    let every: Vec<usize> = (0..inputs.cloud.len()).step_by(stride).collect();
    let z: Vec<f64> = inputs
        .cloud
        .points_at(&every)?
        .iter()
        .map(|p| p[2])
        .collect();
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

/// A DSM as written, kept in memory for the orthophoto.
pub struct DsmMap {
    pub grid: MapGrid,
    pub zone: UtmZone,
    pub values: Vec<f32>,
    pub report: DsmReport,
}

/// What `orthophoto.tif` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrthoReport {
    pub file: String,
    pub epsg: u32,
    pub resolution_m: f64,
    pub width: usize,
    pub height: usize,
    /// Views whose images were sampled.
    pub views: usize,
    pub counts: ortho::OrthoCounts,
    /// Bands of rows coloured one after the other, each with its own views' images.
    #[serde(default = "one_band")]
    pub bands: usize,
    pub overviews: usize,
    pub bytes: u64,
}

fn one_band() -> usize {
    1
}

/// A map on `grid` in `zone` as a Cloud-Optimized GeoTIFF; `vertical`: the CRS of its values
/// when they are heights.
fn write_map(
    path: &Path,
    grid: &MapGrid,
    zone: UtmZone,
    vertical: Option<VerticalCrs>,
    pixels: Pixels,
) -> Result<geoff3d_io::cog::CogSummary, SlrfError> {
    let georef = GeoGrid {
        epsg: zone.epsg(),
        west: grid.west,
        north: grid.north,
        cell: grid.cell,
        vertical_epsg: vertical.map(VerticalCrs::geotiff_code),
    };
    let raster = Raster {
        width: grid.width,
        height: grid.height,
        pixels,
    };
    Ok(write_cog(path, &georef, raster)?)
}

/// Write `dsm.tif` into `out_dir`.
pub fn write_dsm(
    out_dir: &Path,
    inputs: MapInputs,
    settings: &MapSettings,
) -> Result<DsmMap, SlrfError> {
    if inputs.cloud.is_empty() {
        return Err(SlrfError::Run("the fused cloud is empty: no DSM".into()));
    }
    let (cell, gsd) = dsm_resolution(&inputs, settings)?;
    let zone = UtmZone::for_position(inputs.origin.lat, inputs.origin.lon);
    let (grid, values, fill) = match inputs.utm {
        UtmCloud::Bucketed { files, extent } => {
            // The grid covers the extent as it covers the points; the highest point per
            // cell does not depend on the order the files give them in.
            let grid = MapGrid::covering(&extent, cell)?;
            let mut top = dsm::empty(&grid);
            for path in files {
                geoff3d_io::copc::BucketFile::open(path)?
                    .for_each_point(|p| dsm::raise(&mut top, std::iter::once(p), &grid))?;
            }
            let fill = dsm::fill(&mut top, &grid, settings.max_hole_cells);
            (grid, top, fill)
        }
        utm => {
            let utm = match utm {
                UtmCloud::Points(utm) if utm.len() == inputs.cloud.len() => utm,
                _ => geoff3d_io::las::enu_to_utm(
                    inputs.cloud.all_points()?,
                    inputs.origin,
                    zone,
                    &[inputs.cloud.len()],
                ),
            };
            let grid = MapGrid::covering(&utm, cell)?;
            let (values, fill) = dsm::surface(&utm, &grid, settings.max_hole_cells);
            (grid, values, fill)
        }
    };
    let cells_with_points =
        values.iter().filter(|&&v| v != dsm::NODATA).count() - fill.cells_filled;
    let file = "dsm.tif";
    let pixels = Pixels::Float32 {
        values: values.clone(),
        nodata: dsm::NODATA,
    };
    let vertical = inputs.heights.vertical;
    let summary = write_map(&out_dir.join(file), &grid, zone, vertical, pixels)?;
    let report = DsmReport {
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
        heights: inputs.heights.text.clone(),
        vertical_epsg: vertical.map(VerticalCrs::geotiff_code),
    };
    Ok(DsmMap {
        grid,
        zone,
        values,
        report,
    })
}

/// The orthophoto's cell: the user's, else the median GSD rounded up to the millimetre (the
/// images' own detail), never coarser than the DSM's.
fn ortho_resolution(dsm: &DsmMap, settings: &MapSettings) -> Result<f64, SlrfError> {
    match settings.ortho_resolution {
        Some(r) if r.is_finite() && r > 0.0 => Ok(r),
        Some(r) => Err(SlrfError::Setting(format!(
            "orthophoto resolution {r} m must be a positive number of metres"
        ))),
        None => Ok(dsm
            .report
            .gsd_m
            .map_or(dsm.grid.cell / 2.0, |g| (g * 1000.0).ceil() / 1000.0)
            .min(dsm.grid.cell)),
    }
}

/// The orthophoto's grid on `dsm`: the DSM's west/north edges and extent, in cells of the
/// orthophoto's resolution.
pub fn ortho_grid(dsm: &DsmMap, settings: &MapSettings) -> Result<MapGrid, SlrfError> {
    let cell = ortho_resolution(dsm, settings)?;
    let extent = |cells: usize| ((cells as f64 * dsm.grid.cell / cell).ceil() as usize).max(1);
    let grid = MapGrid {
        cell,
        width: extent(dsm.grid.width),
        height: extent(dsm.grid.height),
        ..dsm.grid
    };
    if grid.width.saturating_mul(grid.height) > grid::MAX_CELLS {
        return Err(SlrfError::Setting(format!(
            "a {} × {} orthophoto at {cell} m is more than {} cells: choose a coarser \
             --ortho-resolution",
            grid.width,
            grid.height,
            grid::MAX_CELLS
        )));
    }
    Ok(grid)
}

fn surface(dsm: &DsmMap) -> ortho::DsmSurface<'_> {
    ortho::DsmSurface {
        grid: &dsm.grid,
        values: &dsm.values,
        nodata: dsm::NODATA,
    }
}

/// The orthophoto's cell rows cut into at most `tasks` parts of about equal work
/// ([`ortho::task_rows`]), for [`colour_ortho_rows`] tasks.
pub fn ortho_task_rows(
    dsm: &DsmMap,
    settings: &MapSettings,
    tasks: usize,
) -> Result<Vec<std::ops::Range<usize>>, SlrfError> {
    let grid = ortho_grid(dsm, settings)?;
    Ok(ortho::task_rows(&grid, &surface(dsm), tasks))
}

/// The orthophoto's cell `rows` on `dsm` from the images of `cameras`, `load`ed band by band
/// within `settings.ortho_image_memory`: one part of [`write_orthophoto_parts`]'s image.
pub fn colour_ortho_rows(
    dsm: &DsmMap,
    origin: Geodetic,
    cameras: &[ortho::OrthoCamera],
    load: &ortho::ImageLoader,
    settings: &MapSettings,
    rows: std::ops::Range<usize>,
) -> Result<ortho::OrthoPart, SlrfError> {
    let grid = ortho_grid(dsm, settings)?;
    let frame = local_frame::LocalFrame::new(&grid, dsm.zone, origin);
    ortho::colour_rows(
        &grid,
        &frame,
        &surface(dsm),
        cameras,
        rows,
        settings.ortho_image_memory,
        load,
    )
    .map_err(|e| SlrfError::Setting(format!("{e}; raise --ortho-image-memory")))
}

/// Write `orthophoto.tif` into `out_dir`: the true orthophoto on `dsm` from the images of
/// `cameras`, `load`ed band by band within `settings.ortho_image_memory`. Also returns the views
/// whose images could not be read (by index, with the reason).
pub fn write_orthophoto(
    out_dir: &Path,
    dsm: &DsmMap,
    origin: Geodetic,
    cameras: &[ortho::OrthoCamera],
    load: &ortho::ImageLoader,
    settings: &MapSettings,
) -> Result<(OrthoReport, Vec<(usize, String)>), SlrfError> {
    let grid = ortho_grid(dsm, settings)?;
    let all = colour_ortho_rows(dsm, origin, cameras, load, settings, 0..grid.height)?;
    write_orthophoto_parts(out_dir, dsm, settings, vec![all])
}

/// Write `orthophoto.tif` into `out_dir` from parts that cover its rows in order (coloured by
/// [`colour_ortho_rows`], in this process or in tasks). Also returns the views whose images
/// could not be read (by index, with the reason).
pub fn write_orthophoto_parts(
    out_dir: &Path,
    dsm: &DsmMap,
    settings: &MapSettings,
    parts: Vec<ortho::OrthoPart>,
) -> Result<(OrthoReport, Vec<(usize, String)>), SlrfError> {
    let grid = ortho_grid(dsm, settings)?;
    let image = ortho::assemble(parts, grid.height).map_err(SlrfError::Run)?;
    if let (0, Some((_, first))) = (image.views_used, image.unread.first()) {
        return Err(SlrfError::Run(format!(
            "none of the {} images it needs could be read (the first: {first})",
            image.unread.len()
        )));
    }
    let file = "orthophoto.tif";
    let summary = write_map(
        &out_dir.join(file),
        &grid,
        dsm.zone,
        None,
        Pixels::Rgba8 {
            pixels: image.pixels,
        },
    )?;
    let report = OrthoReport {
        file: file.into(),
        epsg: dsm.zone.epsg(),
        resolution_m: grid.cell,
        width: grid.width,
        height: grid.height,
        views: image.views_used,
        counts: image.counts,
        bands: image.bands,
        overviews: summary.levels.len() - 1,
        bytes: summary.bytes,
    };
    Ok((report, image.unread))
}

/// The default of [`MapSettings::ortho_image_memory`]: 8 GiB.
pub const DEFAULT_ORTHO_IMAGE_MEMORY: u64 = 8 << 30;

/// The orthophoto's cameras, by index as in `cameras` (view name, pose, intrinsics).
pub fn ortho_cameras(cameras: &[(&str, Se3, Pinhole)]) -> Vec<ortho::OrthoCamera> {
    cameras
        .iter()
        .map(|&(_, c2w, k)| ortho::OrthoCamera { c2w, k })
        .collect()
}

/// The loader of the images of `cameras` (by index) from `scene`, at the cameras' (working)
/// resolution.
pub fn scene_images<'a>(
    scene: &'a geoff3d_io::Scene,
    cameras: &'a [(&'a str, Se3, Pinhole)],
) -> impl Fn(usize) -> Result<geoff3d_core::predictor::RgbImage, String> + Sync + 'a {
    move |i: usize| {
        let (name, _, k) = cameras[i];
        let view = scene
            .view_by_name(name)
            .ok_or_else(|| format!("{name}: not in the scene"))?;
        let path = view
            .image_path
            .as_ref()
            .ok_or_else(|| format!("{name}: no image file"))?;
        geoff3d_io::rgb::read_rgb_at(path, k.width, k.height).map_err(|e| e.to_string())
    }
}

/// The orthophoto of a run whose views are images of `scene`, with the cameras by view name:
/// loads the images at the cameras' (working) resolution as the bands need them, skips those
/// that cannot be read and says so in `notes`; an orthophoto that cannot be made is a note too.
pub fn write_orthophoto_from_scene(
    out_dir: &Path,
    dsm: &DsmMap,
    origin: Geodetic,
    scene: &geoff3d_io::Scene,
    cameras: &[(&str, Se3, Pinhole)],
    settings: &MapSettings,
    notes: &mut Vec<String>,
) -> Option<OrthoReport> {
    let geometry = ortho_cameras(cameras);
    let load = scene_images(scene, cameras);
    let made = write_orthophoto(out_dir, dsm, origin, &geometry, &load, settings);
    ortho_outcome(made, &geometry, settings, 1, notes)
}

/// The report of a written orthophoto, with notes on the views left out and on its bands of
/// rows (more than one per part of `parts`: the images did not fit at once); an orthophoto not
/// written is a note.
pub fn ortho_outcome(
    made: Result<(OrthoReport, Vec<(usize, String)>), SlrfError>,
    cameras: &[ortho::OrthoCamera],
    settings: &MapSettings,
    parts: usize,
    notes: &mut Vec<String>,
) -> Option<OrthoReport> {
    match made {
        Ok((report, unread)) => {
            if !unread.is_empty() {
                let reasons: Vec<&str> = unread.iter().map(|(_, e)| e.as_str()).collect();
                notes.push(format!(
                    "orthophoto: {} views left out, their images could not be read: {}",
                    unread.len(),
                    reasons.join("; ")
                ));
            }
            if report.bands > parts {
                let all: u64 = cameras.iter().map(ortho::OrthoCamera::image_bytes).sum();
                notes.push(format!(
                    "orthophoto coloured in {} bands of rows: the images of all {} views need {}, \
                     more than --ortho-image-memory ({}) allows at once",
                    report.bands,
                    cameras.len(),
                    ortho::size_text(all),
                    ortho::size_text(settings.ortho_image_memory)
                ));
            }
            Some(report)
        }
        Err(e) => {
            notes.push(format!("orthophoto.tif not written: {e}"));
            None
        }
    }
}
