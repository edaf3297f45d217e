//! `geoff3d eval`: score a reconstruction against ground truth (SPEC-EVAL.md), print a table
//! and write `metrics.json`.

use anyhow::{bail, Context, Result};
use clap::Args;
use geoff3d_eval::align::IcpIterations;
use geoff3d_eval::evaluate::{evaluate, EvalInput, EvalOptions};
use geoff3d_eval::pose_metrics::NamedPose;
use geoff3d_eval::run_seams::seam_edges_from_run;
use geoff3d_eval::scene_gt::{load_gt_scene, read_cloud, read_gt_views};
use geoff3d_eval::{AlignMode, IcpInit};
use geoff3d_io::cameras_json::read_cameras_json;
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
#[command(
    after_help = "Forms:\n  geoff3d eval OUTDIR --gt SCENE [--align paper|none|cameras] [--icp-iterations converge|paper|N] [--out metrics.json]\n  \
    geoff3d eval --pred-points A.ply --gt-points B.ply [--pred-cameras cameras.json --gt-cameras SCENE_OR_cameras.json]"
)]
pub struct EvalArgs {
    /// Run output directory holding `points.ply` and `cameras.json`.
    pub outdir: Option<PathBuf>,
    /// GT scene directory: `cams/` and either `gt_points.ply|.laz|.las` or `depth/`.
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// Predicted cloud (.ply, .las, .laz), instead of OUTDIR.
    #[arg(long)]
    pub pred_points: Option<PathBuf>,
    /// GT cloud (.ply, .las, .laz), instead of --gt.
    #[arg(long)]
    pub gt_points: Option<PathBuf>,
    /// Predicted cameras (`cameras.json`).
    #[arg(long)]
    pub pred_cameras: Option<PathBuf>,
    /// GT cameras: a scene directory with `cams/`, or a `cameras.json`.
    #[arg(long)]
    pub gt_cameras: Option<PathBuf>,
    /// Alignment before scoring: paper (camera Sim(3) + point ICP), none, cameras.
    #[arg(long, default_value = "paper")]
    pub align: AlignMode,
    /// Start of the point ICP of `--align paper`: the camera Sim(3) (default; the identity
    /// when no cameras match) or the identity (the reference implementation's start).
    #[arg(long, default_value = "cameras")]
    pub icp_init: IcpInit,
    /// Schedule of the point ICP: `converge` (default; point-to-plane with scale until a step
    /// moves no point by more than 1e-6 of the cloud's extent, at most 200 iterations), or N
    /// fixed point-to-point iterations — `paper` (or 8) is the paper's protocol.
    #[arg(long, default_value = "converge", value_name = "converge|paper|N")]
    pub icp_iterations: IcpIterations,
    /// Where to write the metrics (default: OUTDIR/metrics.json, or ./metrics.json).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Base seed of the sub-samples.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

fn cameras_of_json(path: &Path) -> Result<Vec<NamedPose>> {
    let file = read_cameras_json(path)?;
    Ok(file
        .cameras
        .iter()
        .map(|c| NamedPose {
            name: c.name.clone(),
            c2w: c.pose(),
        })
        .collect())
}

/// GT cameras from a scene directory (`cams/`) or a `cameras.json`.
fn gt_cameras_of(path: &Path) -> Result<Vec<NamedPose>> {
    if path.is_dir() {
        Ok(read_gt_views(path)?
            .into_iter()
            .map(|v| NamedPose {
                name: v.name,
                c2w: v.c2w,
            })
            .collect())
    } else {
        cameras_of_json(path)
    }
}

fn points_of(path: &Path, which: &str) -> Result<Vec<[f64; 3]>> {
    let cloud = read_cloud(path).with_context(|| format!("reading the {which} cloud"))?;
    if cloud.is_empty() {
        bail!("{}: the {which} cloud has no point", path.display());
    }
    Ok(cloud.points)
}

/// The evaluation input of a run directory against a GT scene: the fused cloud, the cameras,
/// the GT cloud and cameras, and the seam edges from the chunk artifacts.
pub fn run_input(outdir: &Path, scene: &Path, opts: &EvalOptions) -> Result<EvalInput> {
    let mut notes = Vec::new();
    let pred_points = points_of(&outdir.join("points.ply"), "predicted")?;
    let cams_path = outdir.join("cameras.json");
    let pred_cameras = if cams_path.is_file() {
        Some(cameras_of_json(&cams_path)?)
    } else {
        notes.push(format!("{} not found", cams_path.display()));
        None
    };
    let gt = load_gt_scene(scene, opts.max_points, opts.seed)?;
    notes.extend(gt.notes);
    let seam_edges = seam_edges_from_run(outdir, opts.seed)
        .with_context(|| format!("reading the chunk artifacts of {}", outdir.display()))?;
    let input = EvalInput {
        pred_points,
        gt_points: gt.points,
        pred_cameras,
        gt_cameras: Some(gt.cameras),
        seam_edges,
        notes,
    };
    Ok(input)
}

pub fn run(args: EvalArgs) -> Result<()> {
    let mut opts = EvalOptions {
        align: args.align,
        seed: args.seed,
        icp_init: args.icp_init,
        ..Default::default()
    };
    opts.icp.iterations = args.icp_iterations;
    let notes = Vec::new();
    let (input, default_out) = if let Some(outdir) = &args.outdir {
        if args.pred_points.is_some() || args.gt_points.is_some() {
            bail!("give either OUTDIR --gt SCENE or --pred-points/--gt-points, not both");
        }
        let Some(scene) = &args.gt else {
            bail!("OUTDIR needs --gt SCENE (the ground-truth scene directory)")
        };
        let input = run_input(outdir, scene, &opts)?;
        (input, outdir.join("metrics.json"))
    } else {
        let (Some(pred), Some(gt)) = (&args.pred_points, &args.gt_points) else {
            bail!("give OUTDIR --gt SCENE, or both --pred-points and --gt-points (see --help)");
        };
        if args.pred_cameras.is_some() != args.gt_cameras.is_some() {
            bail!("--pred-cameras and --gt-cameras go together");
        }
        let input = EvalInput {
            pred_points: points_of(pred, "predicted")?,
            gt_points: points_of(gt, "GT")?,
            pred_cameras: args
                .pred_cameras
                .as_deref()
                .map(cameras_of_json)
                .transpose()?,
            gt_cameras: args.gt_cameras.as_deref().map(gt_cameras_of).transpose()?,
            seam_edges: None,
            notes,
        };
        (input, PathBuf::from("metrics.json"))
    };
    let report = evaluate(input, &opts)?;
    print!("{}", report.table());
    let out = args.out.unwrap_or(default_out);
    write_metrics(&report, &out)?;
    eprintln!("metrics written to {}", out.display());
    Ok(())
}

/// Write `metrics.json`; beside a run's report.json, remake the run's report.html with them.
pub fn write_metrics(report: &geoff3d_eval::Report, out: &Path) -> Result<()> {
    let text = serde_json::to_string_pretty(&report.to_json())?;
    std::fs::write(out, text + "\n").with_context(|| format!("writing {}", out.display()))?;
    let run_dir = out.parent().filter(|d| {
        out.file_name() == Some("metrics.json".as_ref()) && d.join("report.json").is_file()
    });
    if let Some(dir) = run_dir {
        if let Err(e) = geoff3d_slrf::report_html::write_report_html(dir, None) {
            eprintln!(
                "note: {} not updated: {e}",
                dir.join("report.html").display()
            );
        }
    }
    Ok(())
}
