//! `geoff3d export dsm|ortho|copc RUN_DIR`: the maps and the COPC point cloud of a finished run
//! made again from its outputs (points.ply, cameras.json, report.json), e.g. at another
//! resolution; and the flags that `reconstruct` shares.

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use geoff3d_io::ply::PointCloud;
use geoff3d_slrf::maps::copc::{write_point_copc, CopcReport};
use geoff3d_slrf::maps::from_run::{
    named_cameras, read_dsm, read_georeferenced_cameras, read_run_report, write_run_report,
};
use geoff3d_slrf::maps::heights::HeightsReport;
use geoff3d_slrf::maps::{
    write_dsm, write_orthophoto_from_scene, DsmReport, Heights, MapInputs, MapSettings,
    OrthoReport, DEFAULT_MAX_HOLE_CELLS, DEFAULT_ORTHO_IMAGE_MEMORY,
};
use std::path::{Path, PathBuf};

/// The maps' flags.
#[derive(Args, Clone, Debug)]
pub struct MapOptions {
    /// Do not write the maps (dsm.tif, orthophoto.tif) of a georeferenced scene.
    #[arg(long)]
    pub no_rasters: bool,
    /// Do not write points.copc.laz (the streaming point cloud) of a georeferenced scene.
    #[arg(long)]
    pub no_copc: bool,
    /// DSM cell size in metres [default: 2× the median ground sampling distance of the working
    /// resolution, at least one fusion voxel].
    #[arg(long, value_parser = positive_metres)]
    pub dsm_resolution: Option<f64>,
    /// Enclosed DSM holes of up to this many cells are interpolated; larger ones stay nodata.
    #[arg(long, default_value_t = DEFAULT_MAX_HOLE_CELLS)]
    pub dsm_max_hole_cells: usize,
    /// Orthophoto cell size in metres [default: the median ground sampling distance of the
    /// working resolution, at most the DSM's cell].
    #[arg(long, value_parser = positive_metres)]
    pub ortho_resolution: Option<f64>,
    #[command(flatten)]
    pub ortho_memory: OrthoMemory,
}

/// How many images the orthophoto holds at once.
#[derive(Args, Clone, Debug)]
pub struct OrthoMemory {
    /// GiB of images the orthophoto holds at once: it is coloured in bands of rows, each from
    /// the images of the views that see it, loaded for the band [default: 8].
    #[arg(long = "ortho-image-memory", value_name = "GIB", value_parser = positive_gib)]
    pub gib: Option<u64>,
}

impl OrthoMemory {
    pub fn bytes(&self) -> u64 {
        self.gib.unwrap_or(DEFAULT_ORTHO_IMAGE_MEMORY)
    }
}

/// A positive number of GiB, as bytes.
fn positive_gib(s: &str) -> Result<u64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v < 1e9 => Ok((v * (1u64 << 30) as f64) as u64),
        _ => Err(format!("{s:?}: expected a positive number of GiB")),
    }
}

impl MapOptions {
    /// The maps' settings, `None` with --no-rasters.
    pub fn settings(&self) -> Option<MapSettings> {
        (!self.no_rasters).then_some(MapSettings {
            dsm_resolution: self.dsm_resolution,
            max_hole_cells: self.dsm_max_hole_cells,
            ortho_resolution: self.ortho_resolution,
            ortho_image_memory: self.ortho_memory.bytes(),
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
    /// The true orthophoto, RUN_DIR/orthophoto.tif, on RUN_DIR/dsm.tif, from the scene's images.
    Ortho(OrthoArgs),
    /// The fused cloud as RUN_DIR/points.copc.laz (Cloud Optimized Point Cloud 1.0, UTM).
    Copc(CopcArgs),
    /// The run's page, RUN_DIR/report.html (plan, chunks, timings, maps, prior residuals,
    /// metrics.json when there).
    Report(ReportArgs),
}

#[derive(Args, Debug)]
pub struct ReportArgs {
    /// Output directory of a finished `geoff3d reconstruct`.
    pub run_dir: PathBuf,
    /// The scene directory, for the camera priors [default: the one recorded in report.json].
    #[arg(long)]
    pub scene: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct CopcArgs {
    /// Output directory of a finished `geoff3d reconstruct`.
    pub run_dir: PathBuf,
}

#[derive(Args, Debug)]
pub struct OrthoArgs {
    /// Output directory of a finished `geoff3d reconstruct` with a dsm.tif.
    pub run_dir: PathBuf,
    /// Orthophoto cell size in metres [default: as `reconstruct`].
    #[arg(long, value_parser = positive_metres)]
    pub ortho_resolution: Option<f64>,
    /// The scene directory [default: the one recorded in report.json].
    #[arg(long)]
    pub scene: Option<PathBuf>,
    #[command(flatten)]
    pub ortho_memory: OrthoMemory,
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
                ..MapSettings::default()
            };
            let report = export_dsm(&args.run_dir, &settings)?;
            println!("{}", describe(&args.run_dir, &report));
            Ok(())
        }
        ExportCommand::Ortho(args) => {
            let report = export_ortho(&args)?;
            println!("{}", describe_ortho(&args.run_dir, &report));
            Ok(())
        }
        ExportCommand::Copc(args) => {
            let report = export_copc(&args.run_dir)?;
            println!("{}", describe_copc(&args.run_dir, &report));
            Ok(())
        }
        ExportCommand::Report(args) => {
            let scene = match &args.scene {
                Some(p) => Some(
                    geoff3d_io::load_scene(p)
                        .with_context(|| format!("loading the scene {}", p.display()))?,
                ),
                None => None,
            };
            let path = geoff3d_slrf::report_html::write_report_html(&args.run_dir, scene.as_ref())?;
            println!("wrote {}", path.display());
            Ok(())
        }
    }
}

/// One line on a written COPC file.
pub fn describe_copc(dir: &Path, r: &CopcReport) -> String {
    format!(
        "{}: {} points in {} octree nodes (levels 0-{}, root spacing {:.3} m, EPSG:{}{}), \
         {:.1} MB",
        dir.join(&r.file).display(),
        r.points,
        r.nodes,
        r.deepest_level,
        r.root_spacing_m,
        r.epsg,
        r.vertical_epsg
            .map_or(String::new(), |v| format!(" + EPSG:{v}")),
        r.bytes as f64 / 1e6
    )
}

/// What the run recorded of its heights (older runs: the DSM's words, or unknown).
fn run_heights(report: &serde_json::Value) -> Heights {
    if let Ok(h) = serde_json::from_value::<HeightsReport>(report["outputs"]["heights"].clone()) {
        return Heights::from(&h);
    }
    Heights::unknown(
        report["outputs"]["dsm"]["heights"]
            .as_str()
            .unwrap_or("unknown: not recorded by the run"),
    )
}

/// The run's fused cloud (`points.ply`) in the origin's UTM zone, converted in the runs of
/// points the run recorded (older runs: as one), so the files made from it are the run's.
fn run_cloud_utm(
    dir: &Path,
    report: &serde_json::Value,
    origin: geoff3d_core::Geodetic,
) -> Result<(PointCloud, Vec<[f64; 3]>)> {
    let path = dir.join("points.ply");
    let cloud = geoff3d_io::ply::read_ply(&path)?;
    let rows: Vec<usize> =
        serde_json::from_value(report["outputs"]["point_rows"].clone()).unwrap_or_default();
    let rows = if rows.iter().sum::<usize>() == cloud.len() {
        rows
    } else {
        Vec::new()
    };
    let utm = geoff3d_io::las::cloud_to_utm(&path, &cloud, origin, &rows)?.1;
    Ok((cloud, utm))
}

/// Make RUN_DIR/points.copc.laz from the run's fused cloud and record it in report.json.
pub fn export_copc(dir: &Path) -> Result<CopcReport> {
    let (_, origin) = read_georeferenced_cameras(dir, "COPC")?;
    let mut report = read_run_report(dir)?;
    let (cloud, utm) = run_cloud_utm(dir, &report, origin)?;
    let copc = write_point_copc(dir, &cloud, Some(&utm), origin, &run_heights(&report))?;
    report["outputs"]["copc"] = serde_json::to_value(&copc)?;
    record_file(&mut report, &copc.file);
    write_run_report(dir, &report)?;
    Ok(copc)
}

/// One line on a written orthophoto.
pub fn describe_ortho(dir: &Path, r: &OrthoReport) -> String {
    format!(
        "{}: {} × {} cells of {} m (EPSG:{}) from {} views, {} coloured ({} blended across \
         views, {} hidden from every view), {} overviews, {:.1} MB",
        dir.join(&r.file).display(),
        r.width,
        r.height,
        r.resolution_m,
        r.epsg,
        r.views,
        r.counts.cells_coloured,
        r.counts.cells_blended,
        r.counts.cells_all_hidden,
        r.overviews,
        r.bytes as f64 / 1e6
    )
}

/// Make RUN_DIR/orthophoto.tif on RUN_DIR/dsm.tif and record it in report.json.
pub fn export_ortho(args: &OrthoArgs) -> Result<OrthoReport> {
    let dir = &args.run_dir;
    let mut report = read_run_report(dir)?;
    let report_path = dir.join("report.json");
    let (cams, origin) = read_georeferenced_cameras(dir, "an orthophoto")?;
    let dsm = read_dsm(dir, &report)?;
    let scene_path = match &args.scene {
        Some(p) => p.clone(),
        None => PathBuf::from(report["extra"]["scene"]["path"].as_str().with_context(|| {
            format!(
                "{}: no scene path recorded; give --scene",
                report_path.display()
            )
        })?),
    };
    let scene = geoff3d_io::load_scene(&scene_path)
        .with_context(|| format!("loading the scene {}", scene_path.display()))?;
    let named = named_cameras(&cams);
    let settings = MapSettings {
        ortho_resolution: args.ortho_resolution,
        ortho_image_memory: args.ortho_memory.bytes(),
        ..MapSettings::default()
    };
    let mut notes = Vec::new();
    let ortho =
        write_orthophoto_from_scene(dir, &dsm, origin, &scene, &named, &settings, &mut notes);
    for n in &notes {
        eprintln!("note: {n}");
    }
    let Some(ortho) = ortho else {
        bail!("no orthophoto written");
    };
    report["outputs"]["ortho"] = serde_json::to_value(&ortho)?;
    record_file(&mut report, "orthophoto.tif");
    write_run_report(dir, &report)?;
    Ok(ortho)
}

fn record_file(report: &mut serde_json::Value, file: &str) {
    if let Some(files) = report["outputs"]["files"].as_array_mut() {
        if !files.iter().any(|f| f == file) {
            files.push(file.into());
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
    let (cams, origin) = read_georeferenced_cameras(dir, "a map")?;
    let mut report = read_run_report(dir)?;
    let report_path = dir.join("report.json");
    let voxel = report["voxel_m"].as_f64().with_context(|| {
        format!(
            "{}: no voxel_m (not a geoff3d run report)",
            report_path.display()
        )
    })?;
    let heights = run_heights(&report);
    let (cloud, utm) = run_cloud_utm(dir, &report, origin)?;
    let cameras: Vec<_> = cams
        .cameras
        .iter()
        .map(|c| (c.pose(), c.pinhole()))
        .collect();
    let inputs = MapInputs {
        cloud: &cloud,
        utm: geoff3d_slrf::maps::UtmCloud::Points(utm),
        cameras: &cameras,
        origin,
        voxel,
        heights: &heights,
    };
    let dsm = write_dsm(dir, inputs, settings)?.report;
    report["outputs"]["dsm"] = serde_json::to_value(&dsm)?;
    record_file(&mut report, "dsm.tif");
    write_run_report(dir, &report)?;
    Ok(dsm)
}
