//! `geoff3d bench …`: benchmarks that print markdown tables. They measure; tests assert.

use anyhow::Result;
use clap::Subcommand;
use geoff3d_slrf::plan::grid::grid_scene;
use geoff3d_slrf::plan::{plan_scene, PlanSettings};
use std::time::Instant;

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// The paper's SLRF ablation on simulated block and corridor scenes (markdown table).
    Ablation(crate::commands::bench_slrf::AblationArgs),
    /// The whole pipeline on large simulated surveys: time per stage and peak RSS, for one or
    /// several sizes (with the growth per view).
    Scale(crate::commands::bench_scale::ScaleArgs),
    /// Pose-prior robustness (the paper's study): default prior noise, 2× noise and
    /// translation priors only, per predictor (default: the small trained GeoFF3D and the
    /// simulated predictor), on simulated block and corridor scenes.
    Priors(crate::commands::bench_priors::PriorsArgs),
    /// Chunk-size sensitivity (the paper's study): M = 20, 30, 40 views per chunk; accuracy,
    /// predictor time per chunk and its memory peak.
    ChunkSize(crate::commands::bench_chunk_size::ChunkSizeArgs),
    /// One training micro-step of a GeoFF3D config (default: full size, 2 views at 224×168):
    /// time and peak memory of forward, backward and the optimiser update.
    TrainStep(crate::commands::bench_train::TrainStepArgs),
    /// The DSM and orthophoto against a simulated scene's exact surface at two GSDs.
    Maps(crate::commands::bench_maps::MapsBenchArgs),
    /// Every file parser under a seeded mutation fuzzer for a fixed budget (zero panics).
    Fuzz(crate::commands::bench_fuzz::FuzzArgs),
    /// Projected wall time of a staged run on 1 / 8 / 64 GPUs: the planner's levels on synthetic
    /// grids × a measured chunk time, the fusion bands and the orthophoto's parts spread over
    /// the same nodes, plus the rest of the finish on one machine (a scale model, not a run).
    Distributed {
        /// View counts, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "2000,20000,200000")]
        views: Vec<usize>,
        /// GPU counts (one chunk at a time per GPU), comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "1,8,64")]
        gpus: Vec<usize>,
        /// Seconds per chunk (measure it: `bench scale` prints the predictor time per chunk).
        #[arg(long)]
        chunk_seconds: f64,
        /// Seconds per 1,000 views of the work on one machine after the chunks: alignment,
        /// exports, maps, and the fusion too unless given as bands (measured by `bench scale`),
        /// scaled linearly with the views.
        #[arg(long)]
        finish_seconds_per_1000_views: f64,
        /// Seconds per 1,000 views of the fusion band tasks, summed (`run fuse` of every band;
        /// measured on a staged run): spread over the nodes, one band per GPU's node at a time.
        #[arg(long, default_value_t = 0.0)]
        band_seconds_per_1000_views: f64,
        /// Seconds per 1,000 views of the orthophoto's part tasks, summed (`run ortho RUN PART`
        /// of every part; measured on a staged run): as many parts as bands, spread the same way.
        #[arg(long, default_value_t = 0.0)]
        ortho_seconds_per_1000_views: f64,
        /// Seconds per 1,000 views of the COPC file's part tasks, summed (`run copc RUN PART`
        /// of every part; measured on a staged run): as many parts as bands, spread the same way.
        #[arg(long, default_value_t = 0.0)]
        copc_seconds_per_1000_views: f64,
        /// Most views per chunk.
        #[arg(long, default_value_t = 30)]
        max_views: usize,
    },
    /// Time the planner (footprints, tree, seams, order) on synthetic lawnmower grids.
    Plan {
        /// View counts to plan, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "1000,10000,100000")]
        views: Vec<usize>,
        /// Runs per size; the table reports the median.
        #[arg(long, default_value_t = 3)]
        repeat: usize,
        /// Most views per chunk.
        #[arg(long, default_value_t = 30)]
        max_views: usize,
    },
}

pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Ablation(a) => crate::commands::bench_slrf::ablation(a),
        BenchCommand::Scale(a) => crate::commands::bench_scale::scale(a),
        BenchCommand::Fuzz(a) => crate::commands::bench_fuzz::fuzz(a),
        BenchCommand::Maps(a) => crate::commands::bench_maps::run(a),
        BenchCommand::Priors(a) => crate::commands::bench_priors::run(a),
        BenchCommand::ChunkSize(a) => crate::commands::bench_chunk_size::run(a),
        BenchCommand::TrainStep(a) => crate::commands::bench_train::run(a),
        BenchCommand::Plan {
            views,
            repeat,
            max_views,
        } => bench_plan(&views, repeat.max(1), max_views),
        BenchCommand::Distributed {
            views,
            gpus,
            chunk_seconds,
            finish_seconds_per_1000_views,
            band_seconds_per_1000_views,
            ortho_seconds_per_1000_views,
            copc_seconds_per_1000_views,
            max_views,
        } => bench_distributed(
            &views,
            &gpus,
            chunk_seconds,
            TaskWork {
                finish: finish_seconds_per_1000_views,
                bands: band_seconds_per_1000_views,
                ortho: ortho_seconds_per_1000_views,
                copc: copc_seconds_per_1000_views,
            },
            max_views,
        ),
    }
}

fn bench_plan(sizes: &[usize], repeat: usize, max_views: usize) -> Result<()> {
    let settings = PlanSettings {
        max_views,
        ..Default::default()
    };
    println!("| views | chunks | seam views | plan time (median of {repeat}) | ns per N·log2 N |");
    println!("|---:|---:|---:|---:|---:|");
    for &n in sizes {
        let scene = grid_scene(n, 100.0);
        let mut times = Vec::with_capacity(repeat);
        let mut last = None;
        for _ in 0..repeat {
            let t = Instant::now();
            let plan = plan_scene(&scene, &settings, &|_, _| {})?;
            times.push(t.elapsed().as_secs_f64());
            last = Some(plan);
        }
        times.sort_by(f64::total_cmp);
        let t = times[times.len() / 2];
        let plan = last.expect("repeat ≥ 1");
        let seams: usize = plan.chunks.iter().map(|c| c.seam_views.len()).sum();
        let nlogn = n as f64 * (n as f64).log2().max(1.0);
        println!(
            "| {n} | {} | {seams} | {:.3} s | {:.1} |",
            plan.chunks.len(),
            t,
            t * 1e9 / nlogn
        );
    }
    Ok(())
}

/// Seconds per 1,000 views of the work after the chunks: on one machine (`finish`), and
/// summed over the fusion band tasks, the COPC part tasks and the orthophoto part tasks.
struct TaskWork {
    finish: f64,
    bands: f64,
    ortho: f64,
    copc: f64,
}

/// The critical path of a staged run: the levels run one after the other, a level of n chunks
/// on G GPUs takes ceil(n / G) chunk times; then the B fusion bands of equal share, ceil(B / G)
/// at a time, the COPC file's parts and the orthophoto's parts (as many each) the same way;
/// then the rest of the finish on one machine.
fn bench_distributed(
    sizes: &[usize],
    gpus: &[usize],
    chunk_seconds: f64,
    work: TaskWork,
    max_views: usize,
) -> Result<()> {
    let TaskWork {
        finish: finish_per_1000,
        bands: bands_per_1000,
        ortho: ortho_per_1000,
        copc: copc_per_1000,
    } = work;
    if !(chunk_seconds > 0.0
        && finish_per_1000 >= 0.0
        && bands_per_1000 >= 0.0
        && ortho_per_1000 >= 0.0
        && copc_per_1000 >= 0.0)
        || gpus.contains(&0)
    {
        anyhow::bail!(
            "--chunk-seconds must be positive, the finish, band, COPC and orthophoto times not \
             negative, --gpus at least 1"
        );
    }
    let settings = PlanSettings {
        max_views,
        ..Default::default()
    };
    println!(
        "Projected wall time of a staged run (SCALE MODEL): {chunk_seconds} s per chunk, \
         fusion bands {bands_per_1000} s, COPC parts {copc_per_1000} s, orthophoto parts \
         {ortho_per_1000} s and the rest of the finish {finish_per_1000} s per 1,000 views; \
         synthetic lawnmower grids, M = {max_views}"
    );
    println!();
    print!(
        "| views | chunks | levels | widest level | bands | band work (s) | COPC part work (s) | \
         orthophoto part work (s) | one-machine finish (s) |"
    );
    for g in gpus {
        print!(" {g} GPU{} (s) |", if *g == 1 { "" } else { "s" });
    }
    println!();
    println!(
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|{}",
        "---:|".repeat(gpus.len())
    );
    for &n in sizes {
        let plan = plan_scene(&grid_scene(n, 100.0), &settings, &|_, _| {})?;
        let levels = geoff3d_slrf::run::levels::propagation_levels(&plan.chunks);
        let widths: Vec<usize> = geoff3d_slrf::run::levels::level_ranges(&levels)
            .iter()
            .map(|(a, b)| b - a)
            .collect();
        let finish = finish_per_1000 * n as f64 / 1000.0;
        let band_work = bands_per_1000 * n as f64 / 1000.0;
        let ortho_work = ortho_per_1000 * n as f64 / 1000.0;
        let copc_work = copc_per_1000 * n as f64 / 1000.0;
        let bands = geoff3d_slrf::run::fusion::default_bands(plan.chunks.len());
        print!(
            "| {n} | {} | {} | {} | {bands} | {band_work:.0} | {copc_work:.0} | {ortho_work:.0} \
             | {finish:.0} |",
            plan.chunks.len(),
            widths.len(),
            widths.iter().max().unwrap_or(&0)
        );
        for &g in gpus {
            let inference: f64 = widths
                .iter()
                .map(|&w| w.div_ceil(g) as f64 * chunk_seconds)
                .sum();
            // The bands, then the COPC parts and the orthophoto's parts (as many each),
            // ceil(B / G) rounds each.
            let rounds = bands.div_ceil(g) as f64 / bands as f64;
            let tasks = (band_work + copc_work + ortho_work) * rounds;
            print!(" {:.0} |", inference + tasks + finish);
        }
        println!();
    }
    Ok(())
}
