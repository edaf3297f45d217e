//! The `geoff3d` command line. Each subcommand lives in its own module under `commands/`;
//! this file only parses arguments and reports errors.

mod commands;
mod progress;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "geoff3d",
    version,
    about = "Large-scale UAV mapping with feed-forward 3D reconstruction (GeoFF3D + SLRF)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the whole product on a built-in simulated survey (and plan the real example images);
    /// the simulated predictor, then the small network trained here; under a minute once built,
    /// outputs in target/geoff3d-demo.
    Demo(commands::demo::DemoArgs),
    /// Read a scene and plan its SLRF chunks (footprints, tree, seams, order).
    Plan(commands::plan::PlanArgs),
    /// Reconstruct a scene end to end (SLRF): poses, fused cloud, LAZ, COLMAP, report.
    Reconstruct(commands::reconstruct::ReconstructArgs),
    /// A reconstruction in stages over one run directory (prepare, chunk, finish), for
    /// executors over several processes or machines.
    #[command(subcommand)]
    Run(commands::stages::RunCommand),
    /// Generate a simulated UAV scene (block or corridor) with exact ground truth.
    Synth(commands::synth::SynthArgs),
    /// Benchmarks that print tables (not tests).
    #[command(subcommand)]
    Bench(commands::bench::BenchCommand),
    /// Score a reconstruction against ground truth (point, pose and seam metrics).
    Eval(commands::eval::EvalArgs),
    /// Make a finished run's maps again from its outputs (e.g. at another resolution).
    #[command(subcommand)]
    Export(commands::export::ExportCommand),
    /// Inspect checkpoints and run the networks on named tensors.
    #[command(subcommand)]
    Weights(commands::weights::WeightsCommand),
    /// Train GeoFF3D with the paper's two-stage recipe (SPEC-TRAIN); `train loss` evaluates
    /// the criterion on named tensors.
    Train(commands::train::TrainArgs),
}

fn main() {
    geoff3d_core::allocator::keep_freed_memory();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("GEOFF3D_LOG")
                .unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => commands::demo::run(args),
        Command::Plan(args) => commands::plan::run(args),
        Command::Reconstruct(args) => commands::reconstruct::run(args),
        Command::Run(cmd) => commands::stages::run(cmd),
        Command::Synth(args) => commands::synth::run(args),
        Command::Bench(cmd) => commands::bench::run(cmd),
        Command::Eval(args) => commands::eval::run(args),
        Command::Weights(cmd) => commands::weights::run(cmd),
        Command::Export(cmd) => commands::export::run(cmd),
        Command::Train(cmd) => commands::train::run(cmd),
    };
    if let Err(err) = result {
        eprintln!("error: {err:#}");
        std::process::exit(1);
    }
}
