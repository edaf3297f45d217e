//! `geoff3d bench priors`: the paper's pose-prior robustness study. The same scenes with the
//! priors perturbed as in the paper, with twice that noise, and with translation priors only
//! (no rotation priors), for each predictor; CD, ATE, S_3D, S_z and GDE, mean ± sd over seeds.

use crate::commands::bench_study::{predictor_options, run_case, run_study, StudyArgs};
use crate::commands::flag_defaults;
use crate::commands::reconstruct::{PerturbArg, RunOptions};
use anyhow::Result;
use clap::Args;

#[derive(Args, Debug)]
pub struct PriorsArgs {
    #[command(flatten)]
    pub study: StudyArgs,
}

/// One prior condition: the factor on the paper's noise, and whether rotation priors are kept.
struct Condition {
    name: &'static str,
    noise: f64,
    rotation_priors: bool,
}

const CONDITIONS: [Condition; 3] = [
    Condition {
        name: "default noise",
        noise: 1.0,
        rotation_priors: true,
    },
    Condition {
        name: "2× noise",
        noise: 2.0,
        rotation_priors: true,
    },
    Condition {
        name: "translation priors only",
        noise: 1.0,
        rotation_priors: false,
    },
];

const METRICS: [(&str, &str); 5] = [
    ("chamfer_l1", "CD (m)"),
    ("ate_rmse", "ATE (m)"),
    ("seam_3d", "S_3D (m)"),
    ("seam_z", "S_z (m)"),
    ("gde_mean_deg", "GDE (°)"),
];

pub fn run(args: PriorsArgs) -> Result<()> {
    let columns: Vec<&str> = METRICS.iter().map(|(_, label)| *label).collect();
    let settings: Vec<String> = CONDITIONS.iter().map(|c| c.name.to_string()).collect();
    run_study(
        &args.study,
        "Pose-prior robustness on SIMULATED scenes (priors perturbed as in the paper: σ 0.5 m horizontal, 0.8 m vertical, 1° yaw, clipped at 2 m / 2 m / 3°; 2× noise doubles every σ and clip; eval defaults)",
        &columns,
        &settings,
        |case| {
            let c = &CONDITIONS[case.setting];
            let run = RunOptions {
                seed: case.seed,
                perturb: Some(PerturbArg::Paper),
                perturb_scale: c.noise,
                no_rotation_priors: !c.rotation_priors,
                ..predictor_options(case.predictor, case.work)?
            };
            let result = run_case(case.scene, case.out, &flag_defaults(), &run)?;
            Ok(METRICS
                .iter()
                .map(|(key, _)| result.metrics.get(key).unwrap_or(f64::NAN))
                .collect())
        },
    )
}
