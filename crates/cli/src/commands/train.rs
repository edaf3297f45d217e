//! `geoff3d train`: the paper's training recipe. Today: the criterion on named tensors.

use anyhow::Context;
use clap::{Args, Subcommand};
use geoff3d_train::criterion::{evaluate_named, TERMS};
use geoff3d_train::Stage;
use std::collections::BTreeMap;
use std::path::PathBuf;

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

pub fn run(cmd: TrainCommand) -> anyhow::Result<()> {
    match cmd {
        TrainCommand::Loss(args) => run_loss(args),
    }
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
