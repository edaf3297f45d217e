//! `geoff3d plan`: read a scene, plan its chunks, print a summary, write plan.json and a plot.

use crate::progress;
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use geoff3d_core::stats::median;
use geoff3d_core::Geodetic;
use geoff3d_io::scene::{AltitudeFrom, Frame, LoadOptions, Scene, SceneKind};
use geoff3d_slrf::plan::footprint::FootprintMode;
use geoff3d_slrf::plan::plot::save_plan_plot;
use geoff3d_slrf::plan::{plan_scene, Pipeline, Plan, PlanSettings};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum FootprintArg {
    PriorPlane,
    Depth,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum AltitudeFromArg {
    /// The GNSS altitude as the images (or priors.csv) give it.
    Gnss,
    /// Take-off height + each image's relative altitude (immune to GNSS altitude drift).
    Relative,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum PipelineArg {
    Hierarchical,
    Temporal,
}

/// Options shared by every command that plans (plan, reconstruct).
#[derive(Args, Clone, Debug)]
pub struct PlanOptions {
    /// Most views per chunk (M, at least 2); core views per chunk are at most ⌊0.7·M⌋.
    #[arg(long, default_value_t = 30, value_parser = parse_max_views)]
    pub max_views: usize,
    /// How view footprints are found: pose priors on a ground plane, or the scene's depth maps.
    #[arg(long, value_enum, default_value = "prior-plane")]
    pub footprints: FootprintArg,
    /// Chunking: the footprint tree (SLRF) or overlapping windows in acquisition order.
    #[arg(long, value_enum, default_value = "hierarchical")]
    pub pipeline: PipelineArg,
    /// Ground height in the scene frame (m) for prior-plane footprints [default: from the
    /// relative altitude, scene.json, or the depth maps; else 0].
    #[arg(long, allow_negative_numbers = true, value_parser = parse_finite)]
    pub ground_height: Option<f64>,
    /// Smallest leaf the tree splits into.
    #[arg(long, default_value_t = 8)]
    pub min_chunk_size: usize,
    /// Origin of the local ENU frame as LAT,LON,H (degrees, degrees, metres) [default:
    /// scene.json's, else the first usable view's position].
    #[arg(long, value_parser = parse_origin, allow_hyphen_values = true)]
    pub origin: Option<Geodetic>,
    /// Which altitude the position priors use: the GNSS altitude, or take-off height +
    /// relative altitude (when the GNSS altitude drifts; needs a relative altitude per image).
    #[arg(long, value_enum, default_value = "gnss")]
    pub altitude_from: AltitudeFromArg,
    /// Plan even when a sanity check fails (views of surveys far apart, a ground plane the
    /// cameras are not above): the problem is then printed as a warning.
    #[arg(long)]
    pub force_plan: bool,
}

impl PlanOptions {
    pub fn settings(&self) -> PlanSettings {
        let mut s = PlanSettings {
            max_views: self.max_views,
            min_chunk_size: self.min_chunk_size,
            pipeline: match self.pipeline {
                PipelineArg::Hierarchical => Pipeline::Hierarchical,
                PipelineArg::Temporal => Pipeline::Temporal,
            },
            ground_height: self.ground_height,
            force: self.force_plan,
            ..Default::default()
        };
        s.footprints.mode = match self.footprints {
            FootprintArg::PriorPlane => FootprintMode::PriorPlane,
            FootprintArg::Depth => FootprintMode::Depth,
        };
        s
    }
}

fn parse_max_views(s: &str) -> std::result::Result<usize, String> {
    let m: usize = s
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a whole number"))?;
    if m < 2 {
        return Err(format!("must be at least 2 views per chunk (got {m})"));
    }
    Ok(m)
}

/// A finite number (NaN and infinities are refused).
pub fn parse_finite(s: &str) -> std::result::Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(x),
        _ => Err(format!("{s:?} is not a finite number")),
    }
}

fn parse_origin(s: &str) -> std::result::Result<Geodetic, String> {
    let parts: Vec<f64> = s
        .split(',')
        .map(|p| {
            p.trim()
                .parse::<f64>()
                .map_err(|_| format!("{p:?} is not a number"))
        })
        .collect::<std::result::Result<_, _>>()?;
    match parts.as_slice() {
        [lat, lon, h] => {
            let g = Geodetic::new(*lat, *lon, *h);
            if g.is_valid() {
                Ok(g)
            } else {
                Err(format!("{s} is not a valid position"))
            }
        }
        _ => Err("expected LAT,LON,H".into()),
    }
}

#[derive(Args, Debug)]
pub struct PlanArgs {
    /// Scene directory (images/ + cams/ + depth/ + priors.csv + scene.json), a bare folder of
    /// drone JPEGs, or a priors.csv file.
    pub scene: PathBuf,
    #[command(flatten)]
    pub options: PlanOptions,
    /// Where to write the plan.
    #[arg(long, default_value = "plan.json")]
    pub out: PathBuf,
    /// Also draw the plan as a PNG (footprints, camera centres, chunks and their order).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Longest side of the plot in pixels (200–8000).
    #[arg(long, default_value_t = 1600, value_parser = clap::value_parser!(u32).range(200..=8000))]
    pub plot_size: u32,
}

/// Read a scene with a progress bar over its image headers.
pub fn load_scene_with_progress(path: &Path, opts: &PlanOptions) -> Result<Scene> {
    let stage = progress::Stage::new("scanning", "images", 0);
    let load = LoadOptions {
        origin: opts.origin,
        altitude_from: match opts.altitude_from {
            AltitudeFromArg::Gnss => AltitudeFrom::Gnss,
            AltitudeFromArg::Relative => AltitudeFrom::Relative,
        },
    };
    let scene = geoff3d_io::scene::load_scene_with(path, &load, &|done, total| {
        stage.update(done as u64, total as u64)
    })
    .with_context(|| format!("cannot read scene {}", path.display()))?;
    stage.finish();
    // The scene's warnings are printed with the plan's (plan_with_progress), which carries them.
    Ok(scene)
}

/// Plan a loaded scene with a progress bar over its footprints; its warnings go to stderr.
pub fn plan_with_progress(scene: &Scene, settings: &PlanSettings) -> Result<Plan> {
    let stage = progress::Stage::new("footprints", "views", 0);
    let plan = plan_scene(scene, settings, &|done, total| {
        stage.update(done as u64, total as u64)
    })
    .with_context(|| format!("cannot plan scene {}", scene.root.display()))?;
    stage.finish();
    for w in &plan.warnings {
        eprintln!("warning: {w}");
    }
    Ok(plan)
}

pub fn run(args: PlanArgs) -> Result<()> {
    let scene = load_scene_with_progress(&args.scene, &args.options)?;
    report_exclusions_if_unplannable(&scene);
    let plan = plan_with_progress(&scene, &args.options.settings())?;
    print!("{}", summary(&scene, &plan));
    write_plan_json(&plan, &args.out)?;
    println!("wrote {}", args.out.display());
    if let Some(p) = &args.plot {
        save_plan_plot(&plan, p, args.plot_size)?;
        println!("wrote {}", p.display());
    }
    Ok(())
}

/// When too few views survive import, say why each was excluded before the error.
pub fn report_exclusions_if_unplannable(scene: &Scene) {
    if scene.n_used() < 2 {
        for v in scene.views.iter().filter(|v| !v.is_used()) {
            eprintln!(
                "excluded {}: {}",
                v.name,
                v.excluded.as_deref().unwrap_or("")
            );
        }
    }
}

/// Write plan.json (pretty-printed).
pub fn write_plan_json(plan: &Plan, path: &Path) -> Result<()> {
    let text = serde_json::to_string_pretty(plan)?;
    std::fs::write(path, text + "\n").with_context(|| format!("cannot write {}", path.display()))
}

fn stats(xs: &[usize]) -> String {
    if xs.is_empty() {
        return "-".into();
    }
    let f: Vec<f64> = xs.iter().map(|&x| x as f64).collect();
    format!(
        "{} / {} / {}",
        xs.iter().min().unwrap(),
        median(&f).unwrap(),
        xs.iter().max().unwrap()
    )
}

/// The human summary of a plan.
pub fn summary(scene: &Scene, plan: &Plan) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let kind = match scene.kind {
        SceneKind::Benchmark => "scene directory",
        SceneKind::JpegFolder => "folder of images",
        SceneKind::PriorsOnly => "priors.csv only",
    };
    let _ = writeln!(
        s,
        "scene      {} ({kind}), {} views",
        scene.root.display(),
        scene.views.len()
    );
    match scene.frame {
        Frame::Enu { origin } => {
            let _ = writeln!(
                s,
                "frame      local ENU about lat {:.8}, lon {:.8}, h {:.3} m",
                origin.lat, origin.lon, origin.h
            );
        }
        Frame::Local => {
            let _ = writeln!(s, "frame      local metric Z-up (no geodetic origin)");
        }
    }
    let used: Vec<&geoff3d_io::View> = scene.views.iter().filter(|v| v.is_used()).collect();
    let excluded: Vec<&geoff3d_io::View> = scene.views.iter().filter(|v| !v.is_used()).collect();
    let _ = writeln!(
        s,
        "views      {} used, {} excluded",
        used.len(),
        excluded.len()
    );
    for v in excluded.iter().take(40) {
        let _ = writeln!(
            s,
            "  excluded {}: {}",
            v.name,
            v.excluded.as_deref().unwrap_or("")
        );
    }
    if excluded.len() > 40 {
        let _ = writeln!(s, "  … and {} more (see plan.json)", excluded.len() - 40);
    }
    let mut k_sources: BTreeMap<String, usize> = BTreeMap::new();
    for v in &used {
        *k_sources
            .entry(format!("{:?}", v.intrinsics_source))
            .or_default() += 1;
    }
    let mut alt: BTreeMap<String, usize> = BTreeMap::new();
    for v in &used {
        *alt.entry(
            v.altitude_kind
                .map_or("unknown".into(), |a| format!("{a:?}")),
        )
        .or_default() += 1;
    }
    let fmt_map = |m: &BTreeMap<String, usize>| {
        m.iter()
            .map(|(k, n)| format!("{k} {n}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let n_rot = used.iter().filter(|v| v.rotation_prior.is_some()).count();
    let nadir = used
        .iter()
        .filter_map(|v| v.rotation_prior)
        .filter(|r| -r[(2, 2)] > 10f64.to_radians().cos())
        .count();
    let _ = writeln!(
        s,
        "priors     positions {} (altitude: {}), rotations {n_rot} ({nadir} nadir within 10°)",
        used.len(),
        fmt_map(&alt)
    );
    let _ = writeln!(s, "intrinsics {}", fmt_map(&k_sources));
    if let Some(v) = used.iter().find(|v| v.intrinsics.is_some()) {
        let k = v.intrinsics.unwrap();
        let _ = writeln!(
            s,
            "           e.g. {}: fx {:.2} fy {:.2} cx {:.2} cy {:.2} at {}×{} ({:.1}° horizontal FOV)",
            v.name, k.fx, k.fy, k.cx, k.cy, k.width, k.height, k.hfov_deg()
        );
    }
    let _ = writeln!(
        s,
        "ground     {:.3} m in the scene frame ({:?})",
        plan.ground_height.value, plan.ground_height.source
    );
    let _ = writeln!(
        s,
        "plan       {:?}, M = {}, target core {}, footprints {:?}",
        plan.pipeline, plan.max_views, plan.target_core, plan.footprint_mode
    );
    let sizes: Vec<usize> = plan
        .chunks
        .iter()
        .map(|c| c.core.len() + c.seam.len())
        .collect();
    let cores: Vec<usize> = plan.chunks.iter().map(|c| c.core.len()).collect();
    let seams: Vec<usize> = plan.chunks.iter().map(|c| c.seam.len()).collect();
    let _ = writeln!(s, "chunks     {}", plan.chunks.len());
    let _ = writeln!(
        s,
        "  views per chunk min / median / max   {}",
        stats(&sizes)
    );
    let _ = writeln!(
        s,
        "  core views                           {}",
        stats(&cores)
    );
    let _ = writeln!(
        s,
        "  seam views                           {} (total {})",
        stats(&seams),
        seams.iter().sum::<usize>()
    );
    let order: Vec<String> = plan
        .chunks
        .iter()
        .take(30)
        .map(|c| format!("{}[{}]", c.id, c.key))
        .collect();
    let more = if plan.chunks.len() > 30 {
        format!(" … ({} more)", plan.chunks.len() - 30)
    } else {
        String::new()
    };
    let _ = writeln!(s, "order      {}{more}", order.join(" → "));
    for n in &plan.notes {
        let _ = writeln!(s, "note       {n}");
    }
    for n in &scene.notes {
        let _ = writeln!(s, "note       {n}");
    }
    s
}
