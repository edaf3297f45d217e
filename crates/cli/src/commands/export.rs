//! `geoff3d export dsm RUN_DIR`: the maps of a finished run made again from its outputs
//! (points.ply, cameras.json, report.json), e.g. at another resolution; and the map flags that
//! `reconstruct` shares.

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use geoff3d_slrf::maps::{write_dsm, DsmReport, MapInputs, MapSettings, DEFAULT_MAX_HOLE_CELLS};
use std::path::{Path, PathBuf};

/// The maps' flags.
#[derive(Args, Clone, Debug)]
pub struct MapOptions {
    /// Do not write the maps (dsm.tif) of a georeferenced scene.
    #[arg(long)]
    pub no_rasters: bool,
    /// DSM cell size in metres [default: 2× the median ground sampling distance of the working
    /// resolution, at least one fusion voxel].
    #[arg(long, value_parser = positive_metres)]
    pub dsm_resolution: Option<f64>,
    /// Enclosed DSM holes of up to this many cells are interpolated; larger ones stay nodata.
    #[arg(long, default_value_t = DEFAULT_MAX_HOLE_CELLS)]
    pub dsm_max_hole_cells: usize,
}

impl MapOptions {
    /// The maps' settings, `None` with --no-rasters.
    pub fn settings(&self) -> Option<MapSettings> {
        (!self.no_rasters).then_some(MapSettings {
            dsm_resolution: self.dsm_resolution,
            max_hole_cells: self.dsm_max_hole_cells,
        })
    }
}

fn positive_metres(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("{s:?}: expected a positive number of metres")),
    }
}

#[derive(Subcommand, Debug)]
pub enum ExportCommand {
    /// The digital surface model, RUN_DIR/dsm.tif (Cloud-Optimized GeoTIFF, UTM).
    Dsm(DsmArgs),
}

#[derive(Args, Debug)]
pub struct DsmArgs {
    /// Output directory of a finished `geoff3d reconstruct`.
    pub run_dir: PathBuf,
    #[arg(long, value_parser = positive_metres)]
    /// DSM cell size in metres [default: as `reconstruct`].
    pub dsm_resolution: Option<f64>,
    /// Enclosed holes of up to this many cells are interpolated.
    #[arg(long, default_value_t = DEFAULT_MAX_HOLE_CELLS)]
    pub dsm_max_hole_cells: usize,
}

pub fn run(cmd: ExportCommand) -> Result<()> {
    match cmd {
        ExportCommand::Dsm(args) => {
            let settings = MapSettings {
                dsm_resolution: args.dsm_resolution,
                max_hole_cells: args.dsm_max_hole_cells,
            };
            let report = export_dsm(&args.run_dir, &settings)?;
            println!("{}", describe(&args.run_dir, &report));
            Ok(())
        }
    }
}

/// One line on a written DSM.
pub fn describe(dir: &Path, r: &DsmReport) -> String {
    format!(
        "{}: {} × {} cells of {} m (EPSG:{}), {} with points, {} filled in {} holes ({} larger \
         holes left), {} overviews, {:.1} MB; heights: {}",
        dir.join(&r.file).display(),
        r.width,
        r.height,
        r.resolution_m,
        r.epsg,
        r.cells_with_points,
        r.fill.cells_filled,
        r.fill.holes_filled,
        r.fill.holes_left,
        r.overviews,
        r.bytes as f64 / 1e6,
        r.heights
    )
}

/// Make RUN_DIR/dsm.tif from the run's outputs and record it in report.json.
pub fn export_dsm(dir: &Path, settings: &MapSettings) -> Result<DsmReport> {
    let cams = geoff3d_io::cameras_json::read_cameras_json(&dir.join("cameras.json"))?;
    let Some(origin) = cams.frame.origin() else {
        bail!(
            "{}: the run's frame is local (no geodetic origin): a map needs a georeferenced scene",
            dir.join("cameras.json").display()
        );
    };
    let report_path = dir.join("report.json");
    let mut report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&report_path)
            .with_context(|| format!("{}: not a finished run", report_path.display()))?,
    )
    .with_context(|| format!("{}: not JSON", report_path.display()))?;
    let voxel = report["voxel_m"].as_f64().with_context(|| {
        format!(
            "{}: no voxel_m (not a geoff3d run report)",
            report_path.display()
        )
    })?;
    let heights = report["outputs"]["dsm"]["heights"]
        .as_str()
        .unwrap_or("unknown: not recorded by the run")
        .to_string();
    let cloud = geoff3d_io::ply::read_ply(&dir.join("points.ply"))?;
    let cameras: Vec<_> = cams
        .cameras
        .iter()
        .map(|c| (c.pose(), c.pinhole()))
        .collect();
    let inputs = MapInputs {
        cloud: &cloud,
        cameras: &cameras,
        origin,
        voxel,
        heights: &heights,
    };
    let dsm = write_dsm(dir, &inputs, settings)?;
    report["outputs"]["dsm"] = serde_json::to_value(&dsm)?;
    let files = report["outputs"]["files"].as_array_mut();
    if let Some(files) = files {
        if !files.iter().any(|f| f == "dsm.tif") {
            files.push("dsm.tif".into());
        }
    }
    let text = serde_json::to_string_pretty(&report)? + "\n";
    geoff3d_io::atomic::write_atomic(&report_path, text.as_bytes())?;
    Ok(dsm)
}
