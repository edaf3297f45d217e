//! `geoff3d bench scale`: the whole pipeline on simulated block surveys of one or several
//! sizes. Each size is reconstructed in a child process, so its peak RSS is the pipeline's
//! alone; the times per stage come from its report. With several sizes it also prints the
//! growth: seconds per view of every stage, fitted through the origin, and the stages whose
//! cost per view grows with the survey. `WORK/scale.json` holds the rows for plotting
//! (`scripts/plot_scale.py`).

use crate::commands::bench_slrf::{cpu_model, synth_scene, work_dir};
use anyhow::{bail, Context, Result};
use clap::Args;
use geoff3d_synth::Preset;
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

#[derive(Args, Debug)]
pub struct ScaleArgs {
    /// Views of the simulated block surveys, comma-separated (e.g. 250,500,1000,2000).
    #[arg(long, value_delimiter = ',', default_value = "2000")]
    pub views: Vec<usize>,
    #[arg(long, default_value_t = 518)]
    pub width: u32,
    #[arg(long, default_value_t = 392)]
    pub height: u32,
    /// Voxel of the fusion (m or `auto`).
    #[arg(long, default_value = "auto")]
    pub voxel: String,
    /// Working directory (WORK/VIEWS/scene and WORK/VIEWS/run per size; several GB at the
    /// defaults) [default: temporary].
    #[arg(long)]
    pub work: Option<std::path::PathBuf>,
    /// The predictor, as for `reconstruct` (e.g. `simulated:PROFILE.toml` with a
    /// `[timing] seconds_per_chunk` to stand in for a network's time).
    #[arg(long, default_value = "simulated")]
    pub predictor: String,
    /// Keep every run's chunk artifacts (by default they are removed once a size with others
    /// after it is measured: about 3 MB per view at the defaults).
    #[arg(long)]
    pub keep_chunks: bool,
}

/// The stages of a run, as (label, report key).
const STAGES: [(&str, &str); 8] = [
    ("predictor calls", "predictor"),
    ("inference beyond the predictor", "inference_rest"),
    ("alignment", "alignment"),
    ("fusion", "fusion"),
    ("export (PLY, LAZ, cameras, COLMAP)", "export"),
    ("COPC", "copc"),
    ("DSM", "dsm"),
    ("orthophoto", "orthophoto"),
];

/// The label of a stage key (the report's key for stages outside STAGES).
fn label(key: &str) -> &str {
    match key {
        "wall" => "process wall time",
        _ => STAGES
            .iter()
            .find(|(_, k)| *k == key)
            .map_or(key, |(l, _)| l),
    }
}

/// One size's measurement (the rows of `scale.json`).
#[derive(Clone, Debug, Serialize)]
struct SizeRow {
    views: usize,
    chunks: u64,
    points: u64,
    wall_s: f64,
    peak_rss_gib: f64,
    /// Seconds per stage, in STAGES order.
    stages: Vec<(String, f64)>,
}

impl SizeRow {
    fn stage(&self, key: &str) -> f64 {
        self.stages
            .iter()
            .find(|(k, _)| k == key)
            .map_or(f64::NAN, |s| s.1)
    }
}

/// Generate the scenes here, then reconstruct each in a child process; print the per-stage
/// times of each size and, with several, their growth.
pub fn scale(args: ScaleArgs) -> Result<()> {
    if args.views.is_empty() || args.views.contains(&0) {
        bail!("--views: give one or more positive view counts");
    }
    let (work, _tmp) = work_dir(&args.work)?;
    let started = Instant::now();
    let mut rows = Vec::new();
    for (i, &n) in args.views.iter().enumerate() {
        eprintln!(
            "[bench scale] {n} views ({}/{}), {:.0} s so far",
            i + 1,
            args.views.len(),
            started.elapsed().as_secs_f64()
        );
        let dir = work.join(n.to_string());
        let row = measure(&args, n, &dir)?;
        print_size(&args, &row);
        if !args.keep_chunks && i + 1 < args.views.len() {
            let chunks = dir.join("run").join("chunks");
            std::fs::remove_dir_all(&chunks)
                .with_context(|| format!("removing {}", chunks.display()))?;
        }
        rows.push(row);
    }
    if rows.len() > 1 {
        print_growth(&rows);
    }
    let json = work.join("scale.json");
    let text = serde_json::to_string_pretty(&serde_json::json!({
        "cpu": cpu_model(),
        "threads": std::thread::available_parallelism().map_or(0, |n| n.get()),
        "width": args.width,
        "height": args.height,
        "predictor": args.predictor,
        "voxel": args.voxel,
        "sizes": rows,
    }))?;
    std::fs::write(&json, text + "\n").with_context(|| format!("writing {}", json.display()))?;
    println!();
    println!(
        "rows written to {} (plot: python scripts/plot_scale.py {} OUT.png)",
        json.display(),
        json.display()
    );
    Ok(())
}

fn measure(args: &ScaleArgs, n: usize, dir: &Path) -> Result<SizeRow> {
    let scene = dir.join("scene");
    if !scene.join("scene.json").is_file() {
        let t = Instant::now();
        synth_scene(Preset::Block, 0, n, args.width, args.height, &scene)?;
        eprintln!(
            "scene generated in {:.0} s (not part of the pipeline)",
            t.elapsed().as_secs_f64()
        );
    }
    let out = dir.join("run");
    let exe = std::env::current_exe()?;
    let t = Instant::now();
    let status = std::process::Command::new(exe)
        .arg("reconstruct")
        .arg(&scene)
        .arg("--out")
        .arg(&out)
        .args(["--force", "--perturb", "paper", "--voxel", &args.voxel])
        .args(["--predictor", &args.predictor])
        .status()?;
    let wall = t.elapsed().as_secs_f64();
    if !status.success() {
        bail!("reconstruct of {} failed ({status})", scene.display());
    }
    let report = out.join("report.json");
    let r: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&report).with_context(|| format!("{}", report.display()))?,
    )
    .with_context(|| format!("{}", report.display()))?;
    let t = &r["timings_s"];
    let f = |k: &str| t[k].as_f64().unwrap_or(f64::NAN);
    let before: Vec<(String, f64)> =
        serde_json::from_value(t["before"].clone()).unwrap_or_default();
    let mut stages: Vec<(String, f64)> = before;
    for (_, key) in STAGES {
        let v = match key {
            // What the chunk loop spent beside the predictor: priors, cache, anchoring and the
            // I/O the overlap did not hide.
            "inference_rest" => f("inference") - f("predictor"),
            k => f(k),
        };
        stages.push((key.to_string(), v));
    }
    Ok(SizeRow {
        views: n,
        chunks: r["counts"]["chunks"].as_u64().unwrap_or(0),
        points: r["counts"]["points"].as_u64().unwrap_or(0),
        wall_s: wall,
        peak_rss_gib: r["peak_rss_bytes"].as_f64().unwrap_or(f64::NAN) / (1u64 << 30) as f64,
        stages,
    })
}

fn print_size(args: &ScaleArgs, row: &SizeRow) {
    println!(
        "Whole pipeline on a SIMULATED block survey: {} views at {}×{}, predictor {}, voxel {}",
        row.views, args.width, args.height, args.predictor, args.voxel
    );
    println!(
        "CPU: {} ({} threads)",
        cpu_model(),
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    println!();
    println!("| stage | seconds | share |");
    println!("|---|---:|---:|");
    for (key, s) in &row.stages {
        println!(
            "| {} | {s:.1} | {:.1}% |",
            label(key),
            100.0 * s / row.wall_s
        );
    }
    println!("| process wall time | {:.1} | 100.0% |", row.wall_s);
    let predictor = row.stage("predictor");
    let maps = row.stage("copc") + row.stage("dsm") + row.stage("orthophoto");
    println!();
    println!(
        "COPC + DSM + orthophoto: {maps:.1} s, {:.2}× the export",
        maps / row.stage("export")
    );
    println!(
        "everything except the predictor: {:.1} s ({:.1}% of the wall time); peak RSS {:.2} GiB; {} chunks, {} fused points",
        row.wall_s - predictor,
        100.0 * (row.wall_s - predictor) / row.wall_s,
        row.peak_rss_gib,
        row.chunks,
        row.points
    );
    if row.chunks > 0 {
        println!(
            "predictor time per chunk: {:.2} s",
            predictor / row.chunks as f64
        );
    }
    println!();
}

/// Least-squares slope through the origin.
fn slope(xs: &[f64], ys: &[f64]) -> f64 {
    let sxy: f64 = xs.iter().zip(ys).map(|(x, y)| x * y).sum();
    let sxx: f64 = xs.iter().map(|x| x * x).sum();
    sxy / sxx
}

/// A stage whose seconds per view at the largest size exceed those at the smallest by more
/// than this factor is called super-linear.
const SUPERLINEAR: f64 = 1.3;

fn print_growth(rows: &[SizeRow]) {
    let views: Vec<f64> = rows.iter().map(|r| r.views as f64).collect();
    println!("Growth with the survey size (seconds per 1,000 views; fit through the origin):");
    println!();
    print!("| stage |");
    for r in rows {
        print!(" {} views (s) |", r.views);
    }
    println!(" fitted s / 1,000 views | per view, largest / smallest |");
    println!("|---|{}---:|---:|", "---:|".repeat(rows.len()));
    let mut keys: Vec<String> = rows[0].stages.iter().map(|s| s.0.clone()).collect();
    keys.push("wall".into());
    let mut superlinear = Vec::new();
    for key in &keys {
        let ys: Vec<f64> = rows
            .iter()
            .map(|r| {
                if key == "wall" {
                    r.wall_s
                } else {
                    r.stage(key)
                }
            })
            .collect();
        let label = label(key);
        print!("| {label} |");
        for y in &ys {
            print!(" {y:.1} |");
        }
        let (first, last) = (ys[0] / views[0], ys[ys.len() - 1] / views[views.len() - 1]);
        let growth = last / first;
        println!(" {:.1} | {growth:.2} |", 1000.0 * slope(&views, &ys));
        // Stages under a second at the smallest size are too noisy to call.
        if growth > SUPERLINEAR && ys[0] >= 1.0 {
            superlinear.push(format!("{label} ({growth:.2}×)"));
        }
    }
    print!("| peak RSS (GiB) |");
    for r in rows {
        print!(" {:.2} |", r.peak_rss_gib);
    }
    let rss: Vec<f64> = rows.iter().map(|r| r.peak_rss_gib).collect();
    println!(" {:.2} GiB | |", 1000.0 * slope(&views, &rss));
    println!();
    if superlinear.is_empty() {
        println!(
            "no stage grows faster than the views (per-view cost within {SUPERLINEAR}× from the smallest to the largest size)"
        );
    } else {
        println!(
            "super-linear (per-view cost more than {SUPERLINEAR}× higher at the largest size): {}",
            superlinear.join(", ")
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slope_through_the_origin() {
        assert!((slope(&[1.0, 2.0, 4.0], &[2.0, 4.0, 8.0]) - 2.0).abs() < 1e-12);
        // Least squares: Σxy / Σxx.
        assert!((slope(&[1.0, 2.0], &[1.0, 3.0]) - 7.0 / 5.0).abs() < 1e-12);
    }
}
