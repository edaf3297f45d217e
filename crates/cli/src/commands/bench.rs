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
    /// The whole pipeline on a large simulated survey: time per stage and peak RSS.
    Scale(crate::commands::bench_slrf::ScaleArgs),
    /// The DSM and orthophoto against a simulated scene's exact surface at two GSDs.
    Maps(crate::commands::bench_maps::MapsBenchArgs),
    /// Every file parser under a seeded mutation fuzzer for a fixed budget (zero panics).
    Fuzz(crate::commands::bench_fuzz::FuzzArgs),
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
        BenchCommand::Scale(a) => crate::commands::bench_slrf::scale(a),
        BenchCommand::Fuzz(a) => crate::commands::bench_fuzz::fuzz(a),
        BenchCommand::Maps(a) => crate::commands::bench_maps::run(a),
        BenchCommand::Plan {
            views,
            repeat,
            max_views,
        } => bench_plan(&views, repeat.max(1), max_views),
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
