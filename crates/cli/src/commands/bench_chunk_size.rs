//! `geoff3d bench chunk-size`: the paper's chunk-size sensitivity. The same scenes planned with
//! at most M views per chunk for each M, for each predictor: CD and ATE, the chunks, the
//! predictor's seconds per chunk and its memory peak, mean ± sd over seeds.

use crate::commands::bench_study::{predictor_options, run_case, run_study, StudyArgs};
use crate::commands::flag_defaults;
use crate::commands::plan::PlanOptions;
use crate::commands::reconstruct::{PerturbArg, RunOptions};
use anyhow::{bail, Result};
use clap::Args;
use geoff3d_core::stats::mean;

#[derive(Args, Debug)]
pub struct ChunkSizeArgs {
    /// Chunk sizes M (most views per chunk), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "20,30,40")]
    pub sizes: Vec<usize>,
    #[command(flatten)]
    pub study: StudyArgs,
}

const COLUMNS: [&str; 6] = [
    "CD (m)",
    "ATE (m)",
    "chunks",
    "predictor s / chunk",
    "predictor s / view",
    "predictor peak (MiB)",
];

pub fn run(args: ChunkSizeArgs) -> Result<()> {
    if let Some(bad) = args.sizes.iter().find(|&&m| m < 2) {
        bail!("--sizes: {bad} views per chunk; a chunk needs at least 2");
    }
    let settings: Vec<String> = args.sizes.iter().map(|m| format!("M = {m}")).collect();
    run_study(
        &args.study,
        "Chunk-size sensitivity on SIMULATED scenes (priors perturbed as in the paper, eval defaults). Predictor seconds and peak: each chunk's `predict` call, one chunk at a time; the peak is the process's resident memory during the call above what it was before (the network's activations and buffers; its weights were resident before), the largest over the run's chunks",
        &COLUMNS,
        &settings,
        |case| {
            let run = RunOptions {
                seed: case.seed,
                perturb: Some(PerturbArg::Paper),
                ..predictor_options(case.predictor, case.work)?
            };
            let plan = PlanOptions {
                max_views: args.sizes[case.setting],
                ..flag_defaults()
            };
            let result = run_case(case.scene, case.out, &plan, &run)?;
            let seconds: Vec<f64> = result.costs.iter().map(|c| c.seconds).collect();
            let views: usize = result.costs.iter().map(|c| c.views).sum();
            let peak_mib = result
                .costs
                .iter()
                .filter_map(|c| c.peak_extra_bytes)
                .max()
                .map_or(f64::NAN, |b| b as f64 / (1u64 << 20) as f64);
            Ok(vec![
                result.metrics.get("chamfer_l1").unwrap_or(f64::NAN),
                result.metrics.get("ate_rmse").unwrap_or(f64::NAN),
                seconds.len() as f64,
                mean(&seconds).unwrap_or(f64::NAN),
                seconds.iter().sum::<f64>() / views.max(1) as f64,
                peak_mib,
            ])
        },
    )
}
