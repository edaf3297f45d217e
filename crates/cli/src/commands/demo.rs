//! `geoff3d demo`: the whole product on a fresh machine in seconds. A built-in simulated block
//! survey is generated, reconstructed with the simulated predictor (prior noise as in the
//! paper), evaluated against its ground truth, and drawn (top view by height, side profile
//! along the flight axis); the same survey is reconstructed again with the small GeoFF3D this
//! project trained (embedded in the binary, `models/geoff3d-small`) and scored beside it; then
//! the real drone images of the example survey are read (EXIF/XMP) and planned.

use crate::commands::eval::{run_input, write_metrics};
use crate::commands::flag_defaults;
use crate::commands::plan::{
    load_scene_with_progress, plan_with_progress, summary as plan_summary, write_plan_json,
    PlanOptions,
};
use crate::commands::reconstruct::{reconstruct_scene, summary, PerturbArg, RunOptions};
use crate::commands::small_network;
use crate::commands::synth::generate_with_progress;
use anyhow::{bail, Context, Result};
use clap::Args;
use geoff3d_eval::evaluate::{evaluate, EvalOptions};
use geoff3d_io::cloud_plot::{render_side_profile, render_top_view, PlotSettings};
use geoff3d_io::ply::read_ply;
use geoff3d_slrf::plan::plot::save_plan_plot;
use geoff3d_slrf::plan::Plan;
use geoff3d_slrf::run::OutputMode;
use geoff3d_synth::{Preset, SynthOptions};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Marker file: a directory holding it was written by `geoff3d demo` and may be replaced.
const MARKER: &str = "geoff3d-demo.txt";

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Output directory (replaced if an earlier demo wrote it); the default is inside the
    /// git-ignored build folder `target/`.
    #[arg(long, default_value = "target/geoff3d-demo")]
    pub out: PathBuf,
    /// Views of the simulated block survey.
    #[arg(long, default_value_t = 150)]
    pub views: usize,
    /// Image width of the simulated survey in pixels (reduced so the demo takes seconds).
    #[arg(long, default_value_t = 320)]
    pub width: u32,
    /// Image height of the simulated survey in pixels.
    #[arg(long, default_value_t = 240)]
    pub height: u32,
    /// Seed of the simulated scene, the prior noise and the predictor's errors.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Real drone images to import and plan after the simulation (skipped when absent).
    #[arg(long, default_value = "../shared/data/mirafiori/images")]
    pub images: PathBuf,
}

fn prepare(out: &Path) -> Result<()> {
    if out.exists() {
        let is_demo = out.join(MARKER).is_file();
        let empty = std::fs::read_dir(out)
            .map(|mut d| d.next().is_none())
            .unwrap_or(false);
        if !is_demo && !empty {
            bail!(
                "{} exists and was not written by `geoff3d demo`; choose another --out",
                out.display()
            );
        }
        if is_demo {
            std::fs::remove_dir_all(out)
                .with_context(|| format!("cannot clear {}", out.display()))?;
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    std::fs::write(
        out.join(MARKER),
        "Written by `geoff3d demo`; the whole directory is replaced by the next demo.\n",
    )
    .with_context(|| format!("cannot write into {}", out.display()))
}

fn save_pictures(rec: &Path, plan: &Plan) -> Result<Vec<PathBuf>> {
    let cloud = read_ply(&rec.join("points.ply"))?;
    let settings = PlotSettings::default();
    let mut written = Vec::new();
    if let Some(c) = render_top_view(&cloud, &settings) {
        let p = rec.join("top_view.png");
        c.save_png(&p)?;
        written.push(p);
    }
    // Side profile through the middle of the survey along the main flight axis, in a 5 m slab.
    let ff = &plan.flight_frame;
    if let Some(c) = render_side_profile(&cloud, ff.origin, ff.along, 5.0, &settings) {
        let p = rec.join("side_profile.png");
        c.save_png(&p)?;
        written.push(p);
    }
    Ok(written)
}

const KEY_METRICS: [(&str, &str); 10] = [
    ("accuracy_mean", "m"),
    ("completeness_mean", "m"),
    ("chamfer_l1", "m"),
    ("fscore_1", ""),
    ("fscore_5", ""),
    ("ate_rmse", "m"),
    ("rot_err_mean_deg", "°"),
    ("gde_mean_deg", "°"),
    ("seam_3d", "m"),
    ("seam_z", "m"),
];

pub fn run(args: DemoArgs) -> Result<()> {
    let started = Instant::now();
    prepare(&args.out)?;
    let scene_dir = args.out.join("scene");
    let rec = args.out.join("reconstruction");
    println!("geoff3d demo: SLRF on a SIMULATED block survey, first with the simulated predictor (ground truth plus seeded errors), then with the small GeoFF3D network this project trained on other simulated scenes.");
    let mut options = SynthOptions::new(Preset::Block, args.seed);
    options.views = Some(args.views);
    options.width = args.width;
    options.height = args.height;
    let written = generate_with_progress(&options, &scene_dir)?;
    println!(
        "1/5 simulated block scene: {} views at {}×{} → {}",
        written.names.len(),
        args.width,
        args.height,
        scene_dir.display()
    );

    // `geoff3d plan` / `geoff3d reconstruct` defaults, with the demo's predictor, seed and
    // perturbation.
    let plan_opts: PlanOptions = flag_defaults();
    let run_opts = RunOptions {
        predictor: "simulated:anchored".into(),
        seed: args.seed,
        perturb: Some(PerturbArg::Paper),
        ..flag_defaults()
    };
    let report = reconstruct_scene(&scene_dir, &rec, &plan_opts, &run_opts, OutputMode::Force)?;
    println!("2/5 reconstruction (priors perturbed as in the paper):");
    print!("{}", summary(&report, &rec));

    let opts = EvalOptions {
        seed: args.seed,
        ..Default::default()
    };
    let metrics = evaluate(run_input(&rec, &scene_dir, &opts)?, &opts)?;
    write_metrics(&metrics, &rec.join("metrics.json"))?;
    println!("3/5 evaluation against the ground truth (--align paper):");
    println!("    {:<20} {:>10}", "metric", "value");
    for (key, unit) in KEY_METRICS {
        let v = metrics.get(key).unwrap_or(f64::NAN);
        println!("    {key:<20} {v:>10.4} {unit}");
    }
    println!("    (all metrics: {})", rec.join("metrics.json").display());
    if rec.join("report.html").is_file() {
        println!(
            "    the run's page, with these metrics: {} (open it in a browser)",
            rec.join("report.html").display()
        );
    }
    let plan: Plan = serde_json::from_str(&std::fs::read_to_string(rec.join("plan.json"))?)?;
    for p in save_pictures(&rec, &plan)? {
        println!("    wrote {}", p.display());
    }

    trained_small_row(&args, &scene_dir, &plan_opts, &metrics)?;

    if args.images.is_dir() {
        println!(
            "5/5 real drone images: EXIF/XMP import and plan of {}",
            args.images.display()
        );
        let scene = load_scene_with_progress(&args.images, &plan_opts)?;
        let plan = plan_with_progress(&scene, &plan_opts.settings())?;
        print!("{}", plan_summary(&scene, &plan));
        let plan_path = args.out.join("real_plan.json");
        write_plan_json(&plan, &plan_path)?;
        let plot = args.out.join("real_plan.png");
        save_plan_plot(&plan, &plot, 1200)?;
        println!("    wrote {} and {}", plan_path.display(), plot.display());
        println!("    (reconstructing real images needs network weights: geoff3d reconstruct DIR --predictor geoff3d --weights FILE)");
    } else {
        println!(
            "5/5 real-image example skipped: {} not found (pass --images DIR)",
            args.images.display()
        );
    }
    println!(
        "demo finished in {:.1} s; every output is in {} ({}; --out DIR to choose another)",
        started.elapsed().as_secs_f64(),
        args.out.display(),
        if args.out.starts_with("target") {
            "inside the git-ignored build folder"
        } else {
            "replaced by the next demo"
        }
    );
    Ok(())
}

/// Step 4: the same survey with the embedded small GeoFF3D, its metrics beside the simulated
/// predictor's.
fn trained_small_row(
    args: &DemoArgs,
    scene_dir: &Path,
    plan_opts: &PlanOptions,
    simulated: &geoff3d_eval::Report,
) -> Result<()> {
    let rec = args.out.join("reconstruction-trained-small");
    let run_opts = RunOptions {
        seed: args.seed,
        perturb: Some(PerturbArg::Paper),
        ..small_network::run_options(&args.out.join("network"))?
    };
    let started = Instant::now();
    reconstruct_scene(scene_dir, &rec, plan_opts, &run_opts, OutputMode::Force)?;
    let opts = EvalOptions {
        seed: args.seed,
        ..Default::default()
    };
    let metrics = evaluate(run_input(&rec, scene_dir, &opts)?, &opts)?;
    write_metrics(&metrics, &rec.join("metrics.json"))?;
    println!(
        "4/5 the same survey with the small GeoFF3D trained by this project (a real network, {} px, {:.1} s) → {}",
        small_network::SIDE,
        started.elapsed().as_secs_f64(),
        rec.display()
    );
    println!(
        "    {:<20} {:>10} {:>14}",
        "metric", "simulated", "trained-small"
    );
    for (key, unit) in KEY_METRICS {
        let a = simulated.get(key).unwrap_or(f64::NAN);
        let b = metrics.get(key).unwrap_or(f64::NAN);
        println!("    {key:<20} {a:>10.4} {b:>14.4} {unit}");
    }
    println!(
        "    (how it was trained and how it compares with a naive baseline: docs/training.md)"
    );
    Ok(())
}
