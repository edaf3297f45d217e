//! SLRF benchmarks on simulated scenes: the paper's ablation (`geoff3d bench ablation`), and
//! the helpers the scale benchmark (`bench_scale`) shares. They print markdown tables; every
//! number is measured in the run that prints it.

use crate::commands::bench_report::{finish, table};
use crate::commands::eval::run_input;
use crate::commands::flag_defaults;
use crate::commands::plan::{PipelineArg, PlanOptions};
use crate::commands::reconstruct::{
    reconstruct_scene, AlignArg, PerturbArg, PropagationOrderArg, RunOptions,
};
use crate::commands::synth::generate_with_progress;
use anyhow::{bail, Context, Result};
use clap::Args;
use geoff3d_eval::evaluate::{evaluate, EvalOptions};
use geoff3d_slrf::run::OutputMode;
use geoff3d_synth::{Preset, SynthOptions};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args, Debug)]
pub struct AblationArgs {
    /// Scene presets, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "block,corridor")]
    pub scenes: Vec<String>,
    /// Seeds (scene, priors perturbation and predictor), comma-separated; at least 3.
    #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
    pub seeds: Vec<u64>,
    /// Views of the block scenes.
    #[arg(long, default_value_t = 160)]
    pub block_views: usize,
    /// Views of the corridor scenes.
    #[arg(long, default_value_t = 240)]
    pub corridor_views: usize,
    #[arg(long, default_value_t = 320)]
    pub width: u32,
    #[arg(long, default_value_t = 240)]
    pub height: u32,
    /// Working directory for the scenes and runs [default: a temporary directory].
    #[arg(long)]
    pub work: Option<PathBuf>,
    /// Also write the table here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Only these variants (their row numbers, from 1, comma-separated) [default: all].
    #[arg(long, value_delimiter = ',')]
    pub variants: Vec<usize>,
}

/// One ablation variant.
struct Variant {
    name: &'static str,
    pipeline: PipelineArg,
    align: AlignArg,
    propagation: bool,
    level_synchronous: bool,
}

const VARIANTS: [Variant; 7] = [
    Variant {
        name: "(a) temporal + Sim(3)",
        pipeline: PipelineArg::Temporal,
        align: AlignArg::Sim3,
        propagation: false,
        level_synchronous: false,
    },
    Variant {
        name: "(b) hierarchical + Sim(3)",
        pipeline: PipelineArg::Hierarchical,
        align: AlignArg::Sim3,
        propagation: false,
        level_synchronous: false,
    },
    Variant {
        name: "(c) + GA-Sim/GA-Rigid",
        pipeline: PipelineArg::Hierarchical,
        align: AlignArg::Ga,
        propagation: false,
        level_synchronous: false,
    },
    Variant {
        name: "(d) Sim(3) + propagation",
        pipeline: PipelineArg::Hierarchical,
        align: AlignArg::Sim3,
        propagation: true,
        level_synchronous: false,
    },
    Variant {
        name: "full (GA + propagation)",
        pipeline: PipelineArg::Hierarchical,
        align: AlignArg::Ga,
        propagation: true,
        level_synchronous: false,
    },
    Variant {
        name: "full, no alignment",
        pipeline: PipelineArg::Hierarchical,
        align: AlignArg::None,
        propagation: true,
        level_synchronous: false,
    },
    Variant {
        name: "full, level-synchronous propagation",
        pipeline: PipelineArg::Hierarchical,
        align: AlignArg::Ga,
        propagation: true,
        level_synchronous: true,
    },
];

const METRICS: [(&str, &str); 7] = [
    ("chamfer_l1", "CD (m)"),
    ("ate_rmse", "ATE (m)"),
    ("seam_3d", "S_3D (m)"),
    ("seam_z", "S_z (m)"),
    ("gde_mean_deg", "GDE (°)"),
    ("fscore_1", "F@1"),
    ("fscore_5", "F@5"),
];

/// `geoff3d reconstruct` defaults with the variant's alignment and propagation.
fn run_options(seed: u64, v: &Variant) -> RunOptions {
    RunOptions {
        predictor: "simulated:anchored".into(),
        align: Some(v.align),
        no_propagation: !v.propagation,
        propagation_order: if v.level_synchronous {
            PropagationOrderArg::Level
        } else {
            PropagationOrderArg::Sequential
        },
        seed,
        perturb: Some(PerturbArg::Paper),
        ..flag_defaults()
    }
}

pub(crate) fn synth_scene(
    preset: Preset,
    seed: u64,
    views: usize,
    w: u32,
    h: u32,
    dir: &Path,
) -> Result<()> {
    let mut o = SynthOptions::new(preset, seed);
    o.views = Some(views);
    o.width = w;
    o.height = h;
    generate_with_progress(&o, dir)?;
    Ok(())
}

/// The given working directory, or a temporary one (kept alive by the returned guard).
pub(crate) fn work_dir(arg: &Option<PathBuf>) -> Result<(PathBuf, Option<tempfile::TempDir>)> {
    match arg {
        Some(w) => Ok((w.clone(), None)),
        None => {
            let tmp = tempfile::tempdir()?;
            Ok((tmp.path().to_path_buf(), Some(tmp)))
        }
    }
}

pub fn ablation(args: AblationArgs) -> Result<()> {
    if args.seeds.len() < 3 {
        bail!(
            "the ablation needs at least 3 seeds (got {})",
            args.seeds.len()
        );
    }
    if let Some(bad) = args
        .variants
        .iter()
        .find(|&&v| v == 0 || v > VARIANTS.len())
    {
        bail!(
            "--variants: {bad} is not a variant (1 to {})",
            VARIANTS.len()
        );
    }
    let selected = |vi: usize| args.variants.is_empty() || args.variants.contains(&(vi + 1));
    let (work, _tmp) = work_dir(&args.work)?;
    let started = Instant::now();
    let mut text = String::new();
    text.push_str(&format!(
        "SLRF ablation on SIMULATED scenes (simulated:anchored predictor, priors perturbed as in the paper, voxel auto, eval --align paper); mean ± sd over seeds {:?}\n\n",
        args.seeds
    ));
    for preset_name in &args.scenes {
        let preset = Preset::parse(preset_name)?;
        let views = match preset {
            Preset::Block => args.block_views,
            Preset::Corridor => args.corridor_views,
        };
        // results[variant][metric] = values over seeds
        let mut results = vec![vec![Vec::new(); METRICS.len()]; VARIANTS.len()];
        for &seed in &args.seeds {
            let scene = work.join(format!("{}_s{seed}", preset.name()));
            if !scene.join("scene.json").is_file() {
                synth_scene(preset, seed, views, args.width, args.height, &scene)?;
            }
            for (vi, v) in VARIANTS.iter().enumerate() {
                if !selected(vi) {
                    continue;
                }
                let out = work.join(format!("{}_s{seed}_v{vi}", preset.name()));
                let mut plan: PlanOptions = flag_defaults();
                plan.pipeline = v.pipeline;
                let run = run_options(seed, v);
                reconstruct_scene(&scene, &out, &plan, &run, OutputMode::Force)
                    .with_context(|| format!("{} seed {seed}: {}", preset.name(), v.name))?;
                let opts = EvalOptions {
                    seed,
                    ..Default::default()
                };
                let m = evaluate(run_input(&out, &scene, &opts)?, &opts)?;
                for (mi, (key, _)) in METRICS.iter().enumerate() {
                    results[vi][mi].push(m.get(key).unwrap_or(f64::NAN));
                }
                eprintln!(
                    "{} seed {seed}: {} done ({:.0} s)",
                    preset.name(),
                    v.name,
                    started.elapsed().as_secs_f64()
                );
            }
        }
        text.push_str(&format!(
            "### {} ({views} views, {}×{})\n\n",
            preset.name(),
            args.width,
            args.height
        ));
        let columns: Vec<&str> = METRICS.iter().map(|(_, label)| *label).collect();
        let rows: Vec<(String, Vec<Vec<f64>>)> = VARIANTS
            .iter()
            .zip(results)
            .enumerate()
            .filter(|(vi, _)| selected(*vi))
            .map(|(_, (v, per_metric))| (v.name.to_string(), per_metric))
            .collect();
        text.push_str(&table("variant", &columns, &rows));
        text.push('\n');
    }
    finish(text, started, &args.out)
}

/// The CPU's model name (Linux /proc/cpuinfo), for benchmark tables: timings from different
/// machines are not comparable.
pub(crate) fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}
