//! `geoff3d bench train-step`: time and peak memory of one training micro-step (forward with
//! the criterion, backward, optionally the AdamW update) of any GeoFF3D config, by default the
//! full-size network (Pi3X-size GeoFF3D) on 2 views at 224×168, from the constructor's
//! initialisation on a small simulated scene. Nothing is written but the scene.

use crate::commands::train::ComputeArgs;
use anyhow::{Context, Result};
use clap::Args;
use geoff3d_model::ModelConfig;
use geoff3d_train::criterion::Criterion;
use geoff3d_train::optim::{clip_global_norm, AdamW, AdamWSettings, ParamGroups};
use geoff3d_train::samples::{make_batch, SampleSettings, TrainingScene};
use geoff3d_train::trainer::{initial_params, micro_step, Init};
use geoff3d_train::Stage;
use std::time::Instant;

#[derive(Args, Debug)]
pub struct TrainStepArgs {
    /// The network: a preset (geoff3d = full size) or a config.json.
    #[arg(long, default_value = "geoff3d")]
    pub model_config: String,
    /// Views of the one sample.
    #[arg(long, default_value_t = 2)]
    pub views: usize,
    /// Image width and height (multiples of 14).
    #[arg(long, default_value_t = 224)]
    pub width: u32,
    #[arg(long, default_value_t = 168)]
    pub height: u32,
    /// Training stage (criterion weights and stop-gradients).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=2))]
    pub stage: u8,
    /// Also clip and take the AdamW update (its moments hold twice the weights' memory).
    #[arg(long)]
    pub with_optimizer: bool,
    #[command(flatten)]
    pub compute: ComputeArgs,
}

fn gib(bytes: Option<u64>) -> String {
    bytes.map_or("n/a".into(), |b| {
        format!("{:.2}", b as f64 / (1u64 << 30) as f64)
    })
}

pub fn run(args: TrainStepArgs) -> Result<()> {
    anyhow::ensure!(
        args.width.is_multiple_of(14)
            && args.height.is_multiple_of(14)
            && args.width > 0
            && args.height > 0,
        "--width and --height must be multiples of 14"
    );
    anyhow::ensure!(args.views >= 2, "--views must be at least 2");
    let stage = Stage::from_number(args.stage).context("--stage must be 1 or 2")?;
    let cfg = ModelConfig::from_preset_or_file(&args.model_config)?;
    let (device, compute) = args.compute.resolve()?;
    let work = tempfile::tempdir()?;
    let mut options = geoff3d_synth::SynthOptions::new(geoff3d_synth::Preset::Block, 0);
    options.views = Some(args.views.max(8));
    options.width = args.width.max(args.height * 4 / 3);
    options.height = options.width * 3 / 4;
    geoff3d_synth::scene_writer::generate_scene(&options, work.path(), &|_| {}, &|| {})?;
    let scene = TrainingScene::load(work.path())?;
    let mut sample = SampleSettings::for_stage(stage);
    sample.fixed_views = Some(args.views);
    sample.images_per_batch = args.views;
    sample.fixed_resolution = Some((args.width, args.height));
    let batch = make_batch(std::slice::from_ref(&scene), &sample, 0, 0, &device)?;

    let started = Instant::now();
    let (mut params, _) = initial_params(&cfg, &Init::Constructor { seed: 0 }, &device)?;
    let init_seconds = started.elapsed().as_secs_f64();
    let after_init = geoff3d_slrf::run::memory::peak_rss_bytes();
    let criterion = Criterion::for_stage(stage);
    let step = micro_step(&cfg, &mut params, &criterion, &batch, 1, compute, &device)?;
    let after_backward = geoff3d_slrf::run::memory::peak_rss_bytes();
    let mut optimizer_seconds = None;
    if args.with_optimizer {
        let started = Instant::now();
        let vars: Vec<&candle_core::Var> = params.vars().iter().map(|(_, v)| v).collect();
        let mut adamw = AdamW::new(&vars, AdamWSettings::default())?;
        let mut grads = step.grads;
        clip_global_norm(&mut grads, 1.0)?;
        let groups = ParamGroups::for_stage(stage);
        let lr: Vec<f64> = params
            .vars()
            .iter()
            .map(|(n, _)| groups.group_of(n).lr)
            .collect();
        let decay: Vec<f64> = params
            .vars()
            .iter()
            .map(|(n, v)| groups.weight_decay_of(n, v.rank()))
            .collect();
        adamw.update(&vars, &grads, &lr, &decay)?;
        optimizer_seconds = Some(started.elapsed().as_secs_f64());
    }
    let peak = geoff3d_slrf::run::memory::peak_rss_bytes();
    let cpu = crate::commands::bench_slrf::cpu_model();
    println!(
        "one stage-{} training micro-step of {} ({} parameters), {} views at {}×{}, {}{}, {} on {} ({} threads)",
        args.stage,
        cfg.model,
        params.value_count(),
        args.views,
        args.width,
        args.height,
        compute.dtype,
        if compute.gradient_checkpointing {
            " with gradient checkpointing"
        } else {
            ""
        },
        args.compute.device,
        cpu,
        candle_core::utils::get_num_threads()
    );
    println!("| part | seconds | peak RSS after (GiB) |");
    println!("|---|---:|---:|");
    println!(
        "| initialise parameters | {init_seconds:.1} | {} |",
        gib(after_init)
    );
    println!("| forward + criterion | {:.1} | |", step.forward_seconds);
    println!(
        "| backward | {:.1} | {} |",
        step.backward_seconds,
        gib(after_backward)
    );
    match optimizer_seconds {
        Some(s) => println!("| clip + AdamW update | {s:.1} | {} |", gib(peak)),
        None => println!("| clip + AdamW update | not run (--with-optimizer) | |"),
    }
    println!("loss {:.4}", step.total);
    Ok(())
}
