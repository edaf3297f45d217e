//! `geoff3d bench maps`: the DSM and the orthophoto against a simulated scene's exact surface,
//! at two ground sampling distances (the same block flown with images of two sizes), with the
//! exact and the default simulated predictor. Prints a markdown table; every number is
//! measured in the run that prints it.

use crate::commands::flag_defaults;
use crate::commands::plan::PlanOptions;
use crate::commands::reconstruct::{reconstruct_scene, RunOptions};
use crate::commands::synth::generate_with_progress;
use anyhow::{bail, Context, Result};
use clap::Args;
use geoff3d_slrf::run::OutputMode;
use geoff3d_synth::surface_truth::{dsm_file_accuracy, ortho_file_psnr};
use geoff3d_synth::{Preset, SynthOptions};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args, Debug)]
pub struct MapsBenchArgs {
    /// Views of the simulated block survey.
    #[arg(long, default_value_t = 250)]
    pub views: usize,
    /// Image sizes (WIDTHxHEIGHT), one GSD each, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "259x196,518x392")]
    pub sizes: Vec<String>,
    /// Seed of the scene and the predictor's errors.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Working directory for the scenes and runs [default: a temporary directory].
    #[arg(long)]
    pub work: Option<PathBuf>,
}

const PREDICTORS: [&str; 2] = ["simulated:exact", "simulated:anchored"];

fn parse_size(s: &str) -> Result<(u32, u32)> {
    let (w, h) = s
        .split_once('x')
        .with_context(|| format!("--sizes: {s:?} is not WIDTHxHEIGHT"))?;
    let (w, h): (u32, u32) = (w.parse()?, h.parse()?);
    if w < 32 || h < 32 {
        bail!("--sizes: {s:?} is too small (at least 32x32)");
    }
    Ok((w, h))
}

/// One scored run.
struct Row {
    size: (u32, u32),
    predictor: &'static str,
    gsd: f64,
    cell: f64,
    acc: geoff3d_synth::surface_truth::DsmAccuracy,
    ortho_cell: f64,
    psnr: f64,
    covered: f64,
    maps_s: f64,
}

pub fn run(args: MapsBenchArgs) -> Result<()> {
    let (work, _tmp) = match &args.work {
        Some(w) => (w.clone(), None),
        None => {
            let t = tempfile::tempdir()?;
            (t.path().to_path_buf(), Some(t))
        }
    };
    let started = Instant::now();
    let mut rows = Vec::new();
    for size in &args.sizes {
        let (w, h) = parse_size(size)?;
        let mut opts = SynthOptions::new(Preset::Block, args.seed);
        opts.views = Some(args.views);
        opts.width = w;
        opts.height = h;
        let scene = work.join(format!("block_{w}x{h}"));
        if !scene.join("scene.json").is_file() {
            generate_with_progress(&opts, &scene)?;
        }
        let truth = geoff3d_synth::plan_scene(&opts)?;
        let cams: Vec<_> = truth.poses.iter().map(|p| (*p, truth.intrinsics)).collect();
        for predictor in PREDICTORS {
            let out = work.join(format!("run_{w}x{h}_{}", predictor.replace(':', "_")));
            let plan: PlanOptions = flag_defaults();
            let run = RunOptions {
                predictor: predictor.into(),
                seed: args.seed,
                ..flag_defaults()
            };
            let r = reconstruct_scene(&scene, &out, &plan, &run, OutputMode::Force)
                .with_context(|| format!("{predictor} on {w}×{h}"))?;
            let dsm = r.outputs.dsm.as_ref().context("no DSM written")?;
            let ortho = r.outputs.ortho.as_ref().context("no orthophoto written")?;
            let (_, acc) =
                dsm_file_accuracy(&truth.world, truth.origin, &cams, &out.join(&dsm.file))?;
            let (ortho_grid, psnr, covered) =
                ortho_file_psnr(&truth.world, truth.origin, &out.join(&ortho.file))?;
            let ortho_cell = ortho_grid.cell;
            rows.push(Row {
                size: (w, h),
                predictor,
                gsd: dsm.gsd_m.unwrap_or(f64::NAN),
                cell: dsm.resolution_m,
                acc,
                ortho_cell,
                psnr,
                covered,
                maps_s: r.timings_s.dsm + r.timings_s.orthophoto,
            });
            eprintln!(
                "{predictor} on {w}×{h} scored ({:.0} s)",
                started.elapsed().as_secs_f64()
            );
        }
    }
    println!(
        "DSM and orthophoto against the exact surface of a SIMULATED block survey ({} views, \
         seed {}, priors unperturbed, default map settings: DSM cell 2 × GSD, orthophoto cell 1 × GSD)",
        args.views, args.seed
    );
    println!();
    println!(
        "| images | predictor | median GSD (m) | DSM cell (m) | completeness | RMSE (m) | mean (m) \
         | median \\|err\\| (m) | p95 \\|err\\| (m) | ortho cell (m) | ortho PSNR (dB) | ortho cells covered | maps (s) |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for r in &rows {
        println!(
            "| {}×{} | {} | {:.3} | {:.3} | {:.1}% | {:.2} | {:+.2} | {:.2} | {:.2} | {:.3} | {:.1} | {:.0}% | {:.1} |",
            r.size.0,
            r.size.1,
            r.predictor,
            r.gsd,
            r.cell,
            100.0 * r.acc.completeness,
            r.acc.rmse_m,
            r.acc.mean_error_m,
            r.acc.median_abs_error_m,
            r.acc.p95_abs_error_m,
            r.ortho_cell,
            r.psnr,
            100.0 * r.covered,
            r.maps_s
        );
    }
    println!();
    println!("total time {:.0} s", started.elapsed().as_secs_f64());
    Ok(())
}
