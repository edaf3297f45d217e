//! `geoff3d weights`: inspect a checkpoint, or run one forward pass on named input tensors.

use anyhow::Context;
use clap::{Args, Subcommand};
use geoff3d_model::runner::{load_network_in, read_inputs, run_traced, write_outputs};
use geoff3d_model::{inspect, ModelConfig};
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum WeightsCommand {
    /// Variant, parameter count, dtypes and missing/unexpected keys of a checkpoint
    /// (safetensors or PyTorch .pth).
    Inspect(InspectArgs),
    /// One forward pass on inputs named as in the parity fixtures (imgs, intrinsics, depths,
    /// poses_c2w, world_translations, world_rotations, mask_*); writes every output and
    /// intermediate under the fixture names.
    Run(RunArgs),
}

#[derive(Args)]
pub struct InspectArgs {
    /// Checkpoint file (.safetensors, or .pth/.pt with the state dict under `model` or bare).
    pub file: PathBuf,
    /// Check the keys against this config (a preset — pi3, pi3x, geoff3d — or a config.json)
    /// instead of the full preset of the detected variant.
    #[arg(long)]
    pub config: Option<String>,
}

#[derive(Args)]
pub struct RunArgs {
    /// A preset (pi3, pi3x, geoff3d) or a config.json such as a parity fixture's.
    #[arg(long)]
    pub config: String,
    /// Checkpoint file (.safetensors, or .pth/.pt) with weights for that config.
    #[arg(long)]
    pub weights: PathBuf,
    /// safetensors file of input tensors.
    #[arg(long)]
    pub inputs: PathBuf,
    /// safetensors file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// cpu, or cuda when built with the `cuda` feature.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Number format of the matrix products: f32, bf16 or f16 [default: f32 on the CPU, bf16
    /// on cuda].
    #[arg(long, value_parser = crate::commands::reconstruct::parse_dtype)]
    pub dtype: Option<geoff3d_model::Precision>,
}

pub fn run(cmd: WeightsCommand) -> anyhow::Result<()> {
    match cmd {
        WeightsCommand::Inspect(args) => run_inspect(args),
        WeightsCommand::Run(args) => run_forward(args),
    }
}

fn list(title: &str, names: &[String]) {
    println!("{title}: {}", names.len());
    for n in names {
        println!("  {n}");
    }
}

fn run_inspect(args: InspectArgs) -> anyhow::Result<()> {
    let cfg = args
        .config
        .as_deref()
        .map(ModelConfig::from_preset_or_file)
        .transpose()?;
    let r = inspect::inspect(&args.file, cfg.as_ref())?;
    println!("file: {}", args.file.display());
    println!(
        "variant: {}",
        r.variant.map(|v| v.name()).unwrap_or("unknown")
    );
    println!("tensors: {}", r.tensors);
    println!("parameters: {}", r.parameters);
    let dtypes: Vec<String> = r.dtypes.iter().map(|(d, n)| format!("{d} ×{n}")).collect();
    println!("dtypes: {}", dtypes.join(", "));
    println!("checked against: {}", r.config_name);
    list("missing", &r.missing);
    list("mis-shaped", &r.mismatched);
    list("unexpected", &r.unexpected);
    Ok(())
}

fn run_forward(args: RunArgs) -> anyhow::Result<()> {
    let cfg = ModelConfig::from_preset_or_file(&args.config)?;
    let device = geoff3d_model::device::device_from_name(&args.device)?;
    let precision = args
        .dtype
        .unwrap_or_else(|| geoff3d_model::Precision::default_for(&device));
    let (net, report) = load_network_in(&cfg, &args.weights, &device, precision)?;
    if !report.unexpected.is_empty() {
        eprintln!(
            "note: {} unused tensors in {}",
            report.unexpected.len(),
            args.weights.display()
        );
    }
    let inputs = read_inputs(&args.inputs, &device)?;
    let started = std::time::Instant::now();
    let outputs = run_traced(&net, &inputs)?;
    let secs = started.elapsed().as_secs_f64();
    write_outputs(&args.out, &outputs)
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "{} tensors written to {} (forward {secs:.3} s, {precision})",
        outputs.len(),
        args.out.display()
    );
    Ok(())
}
