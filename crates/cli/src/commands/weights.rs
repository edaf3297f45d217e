//! `geoff3d weights`: inspect a checkpoint, or run one forward pass on named input tensors.

use anyhow::Context;
use clap::{Args, Subcommand};
use geoff3d_model::family::{load_any, AnyConfig, AnyNetwork};
use geoff3d_model::inspect;
use geoff3d_model::runner::{read_inputs, write_outputs};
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
    /// Write deterministic synthetic weights for a config as a .safetensors checkpoint, for
    /// timing runs and GPU checks: the right names and sizes, not a trained network.
    Init(InitArgs),
    /// Compare a tensor file (e.g. the output of `weights run`) with a reference: max|Δ| /
    /// max|ref| per tensor; fails when any exceeds --tolerance.
    Compare(CompareArgs),
}

#[derive(Args)]
pub struct InspectArgs {
    /// Checkpoint file (.safetensors, or .pth/.pt with the state dict under `model` or bare).
    pub file: PathBuf,
    /// Check the keys against this config (a preset — pi3, pi3x, geoff3d, vggt — or a
    /// config.json) instead of the full preset of the detected network.
    #[arg(long)]
    pub config: Option<String>,
}

#[derive(Args)]
pub struct RunArgs {
    /// A preset (pi3, pi3x, geoff3d, vggt) or a config.json such as a parity fixture's.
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

#[derive(Args)]
pub struct InitArgs {
    /// A preset (pi3, pi3x, geoff3d, vggt) or a config.json.
    #[arg(long)]
    pub config: String,
    /// The .safetensors file to write (f32).
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args)]
pub struct CompareArgs {
    /// The tensors to check (.safetensors).
    pub output: PathBuf,
    /// The reference tensors (.safetensors), e.g. a parity fixture's outputs.safetensors.
    pub reference: PathBuf,
    /// Only these tensors (comma-separated names) [default: every tensor of the reference].
    #[arg(long, value_delimiter = ',')]
    pub keys: Option<Vec<String>>,
    /// Largest allowed max|Δ| / max|ref| of any tensor.
    #[arg(long, default_value_t = 1e-4)]
    pub tolerance: f32,
}

pub fn run(cmd: WeightsCommand) -> anyhow::Result<()> {
    match cmd {
        WeightsCommand::Inspect(args) => run_inspect(args),
        WeightsCommand::Run(args) => run_forward(args),
        WeightsCommand::Init(args) => run_init(args),
        WeightsCommand::Compare(args) => run_compare(args),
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
        .map(AnyConfig::from_preset_or_file)
        .transpose()?;
    let r = inspect::inspect(&args.file, cfg.as_ref())?;
    println!("file: {}", args.file.display());
    println!("variant: {}", r.network.unwrap_or("unknown"));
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
    let cfg = AnyConfig::from_preset_or_file(&args.config)?;
    let device = geoff3d_model::device::device_from_name(&args.device)?;
    let precision = args
        .dtype
        .unwrap_or_else(|| geoff3d_model::Precision::default_for(&device));
    let (net, report) = load_any(&cfg, &args.weights, &device, precision)?;
    if !report.unexpected.is_empty() {
        eprintln!(
            "note: {} unused tensors in {}",
            report.unexpected.len(),
            args.weights.display()
        );
    }
    let inputs = read_inputs(&args.inputs, &device)?;
    if let AnyNetwork::Vggt(_) = &net {
        let priors = inputs.prior_names();
        if !priors.is_empty() {
            eprintln!(
                "note: VGGT takes images only; ignored: {}",
                priors.join(", ")
            );
        }
    }
    let started = std::time::Instant::now();
    let outputs = net.run_traced(&inputs)?;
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

fn run_init(args: InitArgs) -> anyhow::Result<()> {
    let cfg = AnyConfig::from_preset_or_file(&args.config)?;
    let s =
        geoff3d_model::synthetic_checkpoint::write_synthetic_manifest(&cfg.manifest()?, &args.out)?;
    println!(
        "{}: {} tensors, {} parameters and buffers, {:.1} MB of synthetic f32 weights (not trained)",
        args.out.display(),
        s.tensors,
        s.parameters,
        s.bytes as f64 / 1e6
    );
    Ok(())
}

fn run_compare(args: CompareArgs) -> anyhow::Result<()> {
    let diffs =
        geoff3d_model::compare::compare_files(&args.output, &args.reference, args.keys.as_deref())?;
    let width = diffs.iter().map(|d| d.name.len()).max().unwrap_or(4).max(6);
    println!(
        "{:<width$}  {:>11}  {:>11}  {:>11}",
        "tensor", "max|Δ|", "max|ref|", "relative"
    );
    for d in &diffs {
        println!(
            "{:<width$}  {:>11.3e}  {:>11.3e}  {:>11.3e}",
            d.name,
            d.max_abs_diff,
            d.max_abs_ref,
            d.relative()
        );
    }
    let worst = diffs
        .iter()
        .max_by(|a, b| a.relative().total_cmp(&b.relative()));
    let over: Vec<&str> = diffs
        .iter()
        .filter(|d| d.relative().is_nan() || d.relative() > args.tolerance)
        .map(|d| d.name.as_str())
        .collect();
    match worst {
        None => anyhow::bail!("no tensors compared"),
        Some(w) if over.is_empty() => {
            println!(
                "{} tensors within {:.1e}; worst {} at {:.3e}",
                diffs.len(),
                args.tolerance,
                w.name,
                w.relative()
            );
            Ok(())
        }
        Some(w) => anyhow::bail!(
            "{} of {} tensors exceed the tolerance {:.1e} (worst {} at {:.3e}): {}",
            over.len(),
            diffs.len(),
            args.tolerance,
            w.name,
            w.relative(),
            over.join(", ")
        ),
    }
}
