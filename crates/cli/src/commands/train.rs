//! `geoff3d train`: the paper's two-stage training of GeoFF3D (SPEC-TRAIN), and its criterion
//! on named tensors (`geoff3d train loss`).

use crate::progress::{human_duration, Stage as ProgressStage};
use anyhow::Context;
use clap::{Args, Subcommand};
use geoff3d_model::{ModelConfig, Precision};
use geoff3d_train::criterion::{evaluate_named, TERMS};
use geoff3d_train::trainer::log::StepLog;
use geoff3d_train::trainer::{train, Compute, Init, Progress, TrainConfig};
use geoff3d_train::Stage;
use std::collections::BTreeMap;
use std::path::PathBuf;

#[derive(Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct TrainArgs {
    #[command(subcommand)]
    pub command: Option<TrainCommand>,
    #[command(flatten)]
    pub run: TrainRunArgs,
}

/// `geoff3d train --stage 1|2 --data DIR… (--init W | --model-config C) --out RUN`.
#[derive(Args)]
pub struct TrainRunArgs {
    /// Training stage (1: 224 px, world points without gradient into the local geometry;
    /// 2: 518 px, everything in the graph).
    #[arg(long, required = true, value_parser = clap::value_parser!(u8).range(1..=2))]
    pub stage: Option<u8>,
    /// Scene directories with images/, cams/ and depth/ (e.g. `geoff3d synth` output).
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// Start from these weights (.safetensors or .pth; Pi3X or GeoFF3D); GeoFF3D-only layers
    /// take the constructor's initialisation. The architecture is --model-config's, else the
    /// full-size GeoFF3D.
    #[arg(long, required_unless_present = "model_config")]
    pub init: Option<PathBuf>,
    /// The network's config (a preset or config.json); without --init, training starts from
    /// the constructor's initialisation of it.
    #[arg(long)]
    pub model_config: Option<String>,
    /// Run directory: config.json, log.jsonl, checkpoint-last.safetensors, optimizer state.
    #[arg(long, required = true)]
    pub out: Option<PathBuf>,
    /// Optimiser steps (each accumulates --accumulation micro-batches).
    #[arg(long, default_value_t = 1000)]
    pub steps: u64,
    /// Continue the run in --out from its last checkpoint (same flags).
    #[arg(long)]
    pub resume: bool,
    #[command(flatten)]
    pub compute: ComputeArgs,
    /// Seed of every random choice (batches, augmentation, priors, initialisation).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Micro-batches per optimiser step [default: 24 in stage 1, 16 in stage 2].
    #[arg(long)]
    pub accumulation: Option<usize>,
    /// Peak learning rate of the default group; the per-module rates keep their ratios
    /// [default: 1e-5 in stage 1, 5e-6 in stage 2].
    #[arg(long)]
    pub lr: Option<f64>,
    /// Every module at --lr instead of the stage's per-module rates (made for a pretrained
    /// Pi3X; from scratch they would all but freeze the encoder).
    #[arg(long)]
    pub uniform_lr: bool,
    /// Long side of the training images, a multiple of 14 [default: 224 / 518].
    #[arg(long)]
    pub resolution: Option<u32>,
    /// Most views per sample [default: 12 / 8].
    #[arg(long)]
    pub max_views: Option<usize>,
    /// Images per micro-batch (samples = images / views) [default: 12 / 8].
    #[arg(long)]
    pub images_per_batch: Option<usize>,
    /// Checkpoint every this many steps (and at the end).
    #[arg(long, default_value_t = 50)]
    pub checkpoint_every: u64,
    /// Stop after this many steps in this invocation (a preemptible job's share), with a
    /// checkpoint; `--resume` continues the run exactly.
    #[arg(long)]
    pub stop_after: Option<u64>,
}

/// Where and how a training micro-step computes (`train` and `bench train-step`).
#[derive(Args, Debug)]
pub struct ComputeArgs {
    /// cpu, or cuda when built with the `cuda` feature.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Number format of the network's matrix products: f32, bf16 or f16 (autocast as the
    /// reference: weights, normalisations and the criterion stay f32) [default: bf16 on
    /// cuda, f32 on the cpu].
    #[arg(long)]
    pub dtype: Option<String>,
    /// Recompute every encoder, decoder and point/confidence decoder block, and the conv
    /// heads' residual blocks and output branches, in the backward pass instead of keeping
    /// their activations (the reference's gradient checkpointing, extended to the heads): the
    /// memory of one block's activations for about a third more arithmetic.
    #[arg(long)]
    pub gradient_checkpointing: bool,
}

impl ComputeArgs {
    /// The device, and the micro-step settings on it (`--dtype` defaults to the device's).
    pub fn resolve(&self) -> anyhow::Result<(candle_core::Device, Compute)> {
        let device = geoff3d_model::device::device_from_name(&self.device)?;
        let dtype = match &self.dtype {
            Some(name) => name.parse::<Precision>()?,
            None => Precision::default_for(&device),
        };
        let compute = Compute {
            dtype,
            gradient_checkpointing: self.gradient_checkpointing,
        };
        Ok((device, compute))
    }
}

#[derive(Subcommand)]
pub enum TrainCommand {
    /// Evaluate a stage's training criterion (SPEC-TRAIN §5) on named tensors, as in the loss
    /// fixtures: `gt.*` with `pred.*` and/or `model.*`; writes `loss.*`, `weight.*`, `part.*`
    /// and the gradients `grad.pred.*` / `grad.model.*`.
    Loss(LossArgs),
}

#[derive(Args)]
pub struct LossArgs {
    /// Training stage whose weights and stop-gradients to use.
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=2))]
    pub stage: u8,
    /// safetensors file with the batch (`gt.*`) and the predictions (`pred.*`, `model.*`).
    #[arg(long)]
    pub inputs: PathBuf,
    /// safetensors file to write.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    match args.command {
        Some(TrainCommand::Loss(loss)) => run_loss(loss),
        None => run_training(args.run),
    }
}

/// Progress bar (or plain lines with ETA) over the optimiser steps, with the latest loss.
struct StepProgress {
    stage: ProgressStage,
    first: Option<u64>,
}

impl Progress for StepProgress {
    fn step(&mut self, record: &StepLog, total: u64) {
        let first = *self.first.get_or_insert(record.step - 1);
        self.stage.update(record.step - first, total - first);
        self.stage.message(&format!("loss {:.4}", record.loss));
    }
}

fn run_training(args: TrainRunArgs) -> anyhow::Result<()> {
    let stage_number = args.stage.context("--stage is required")?;
    let stage = Stage::from_number(stage_number).context("--stage must be 1 or 2")?;
    let out = args.out.context("--out is required")?;
    let model = match &args.model_config {
        Some(config) => ModelConfig::from_preset_or_file(config)?,
        None => ModelConfig::preset("geoff3d").context("the geoff3d preset")?,
    };
    let init = match &args.init {
        Some(weights) => Init::Checkpoint(weights.clone()),
        None => Init::Constructor { seed: args.seed },
    };
    let mut config = TrainConfig::for_stage(stage, args.data.clone(), &model, init)?;
    config.steps = args.steps;
    config.seed = args.seed;
    config.checkpoint_every = args.checkpoint_every.max(1);
    if let Some(a) = args.accumulation {
        anyhow::ensure!(a >= 1, "--accumulation must be at least 1");
        config.accumulation = a;
    }
    if let Some(lr) = args.lr {
        anyhow::ensure!(lr > 0.0 && lr.is_finite(), "--lr must be positive");
        config.lr = lr;
    }
    config.uniform_lr = args.uniform_lr;
    if let Some(side) = args.resolution {
        anyhow::ensure!(
            side >= 28 && side.is_multiple_of(14),
            "--resolution must be a multiple of 14, at least 28"
        );
        config.long_side = side;
    }
    if let Some(v) = args.max_views {
        anyhow::ensure!(v >= 2, "--max-views must be at least 2");
        config.max_views = v;
    }
    if let Some(i) = args.images_per_batch {
        anyhow::ensure!(i >= 1, "--images-per-batch must be at least 1");
        config.images_per_batch = i;
    }
    let (device, compute) = args.compute.resolve()?;
    config.compute = compute;
    let mut progress = StepProgress {
        stage: ProgressStage::new("train", "steps", config.steps),
        first: None,
    };
    let started = std::time::Instant::now();
    let trained = train(
        &config,
        &out,
        args.resume,
        args.stop_after,
        &device,
        &mut progress,
    )
    .with_context(|| format!("training into {}", out.display()))?;
    progress.stage.finish();
    if !trained.initialised_from_constructor.is_empty() {
        eprintln!(
            "note: {} parameters were not in the --init checkpoint and started from the constructor's initialisation",
            trained.initialised_from_constructor.len()
        );
    }
    match trained.last {
        Some(last) => println!(
            "stage {stage_number}: step {} of {}, loss {:.5} (terms {:.4} / {:.4} / {:.4} / {:.4}), {} parameters, {}; run in {}",
            last.step,
            config.steps,
            last.loss,
            last.factored_geometry,
            last.world_points,
            last.world_pose,
            last.gravity,
            trained.parameters,
            human_duration(started.elapsed().as_secs_f64()),
            out.display()
        ),
        None => println!(
            "no step run in this invocation: {} is at step {} of {}",
            out.display(),
            trained.start,
            config.steps
        ),
    }
    Ok(())
}

fn scalar(outputs: &BTreeMap<String, candle_core::Tensor>, key: &str) -> anyhow::Result<f32> {
    let t = outputs
        .get(key)
        .with_context(|| format!("the criterion produced no `{key}`"))?;
    Ok(t.to_scalar::<f32>()?)
}

fn run_loss(args: LossArgs) -> anyhow::Result<()> {
    let stage = Stage::from_number(args.stage).context("--stage must be 1 or 2")?;
    let inputs = candle_core::safetensors::load(&args.inputs, &candle_core::Device::Cpu)
        .with_context(|| format!("reading tensors from {}", args.inputs.display()))?;
    let evaluation = evaluate_named(stage, &inputs)
        .with_context(|| format!("evaluating the criterion on {}", args.inputs.display()))?;
    let outputs: BTreeMap<String, candle_core::Tensor> = evaluation.outputs.into_iter().collect();
    println!(
        "stage {} criterion on {}",
        args.stage,
        args.inputs.display()
    );
    println!("| term | weight | value | weighted |");
    println!("|---|---:|---:|---:|");
    for term in TERMS {
        let w = scalar(&outputs, &format!("weight.{term}"))?;
        let v = scalar(&outputs, &format!("loss.{term}"))?;
        println!("| {term} | {w} | {v:.7} | {:.7} |", w * v);
    }
    println!("| total | | {:.7} | |", scalar(&outputs, "loss.total")?);
    println!(
        "back-propagated (total·2/views): {:.7}",
        scalar(&outputs, "loss.total_x_2_over_n")?
    );
    if let Some(model_level) = outputs.get("loss.total_model_level") {
        println!(
            "from the network outputs: {:.7}",
            model_level.to_scalar::<f32>()?
        );
    }
    geoff3d_model::runner::write_outputs(&args.out, &outputs)
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!("wrote {} tensors to {}", outputs.len(), args.out.display());
    Ok(())
}
