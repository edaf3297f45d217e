//! What the paper's setting studies (`bench priors`, `bench chunk-size`) share: the predictors
//! they compare, one reconstruction of a simulated scene scored against its ground truth with
//! the predictor's cost per chunk measured, and the mean ± sd tables.

use crate::commands::bench_report::{finish, table};
use crate::commands::bench_slrf::{cpu_model, synth_scene, work_dir};
use crate::commands::eval::run_input;
use crate::commands::flag_defaults;
use crate::commands::plan::PlanOptions;
use crate::commands::reconstruct::{prepare_run, reconstruct_with_progress, RunOptions};
use crate::commands::small_network;
use crate::progress::human_duration;
use anyhow::{bail, Context, Result};
use clap::Args;
use geoff3d_core::allocator::release_freed_memory;
use geoff3d_core::predictor::{Capabilities, ChunkInput, ChunkPrediction, PredictError, Predictor};
use geoff3d_eval::evaluate::{evaluate, EvalOptions};
use geoff3d_slrf::run::memory::{current_rss_bytes, peak_rss_bytes, reset_peak_rss};
use geoff3d_slrf::run::OutputMode;
use geoff3d_synth::Preset;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// The scenes, seeds and predictors of a study.
#[derive(Args, Debug)]
pub struct StudyArgs {
    /// Scene presets, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "block,corridor")]
    pub scenes: Vec<String>,
    /// Seeds (scene, priors perturbation and predictor), comma-separated; at least 3.
    #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
    pub seeds: Vec<u64>,
    /// Predictors, comma-separated: `trained-small` (the small GeoFF3D trained by this
    /// project, embedded, run at 112 px) or any `--predictor` of `reconstruct` that needs no
    /// weights (`simulated:anchored`, `ground-plane`, …).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "trained-small,simulated:anchored"
    )]
    pub predictors: Vec<String>,
    /// Views of the block scenes.
    #[arg(long, default_value_t = 120)]
    pub block_views: usize,
    /// Views of the corridor scenes.
    #[arg(long, default_value_t = 160)]
    pub corridor_views: usize,
    /// Image size of the simulated scenes (the trained network was trained on 160×120).
    #[arg(long, default_value_t = 160)]
    pub width: u32,
    #[arg(long, default_value_t = 120)]
    pub height: u32,
    /// Working directory for the scenes and runs [default: a temporary directory].
    #[arg(long)]
    pub work: Option<PathBuf>,
    /// Also write the table here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

impl StudyArgs {
    pub fn check(&self) -> Result<()> {
        if self.seeds.len() < 3 {
            bail!("a study needs at least 3 seeds (got {})", self.seeds.len());
        }
        for p in &self.predictors {
            if p != TRAINED_SMALL && ["geoff3d", "pi3x", "pi3"].contains(&p.as_str()) {
                bail!("--predictors {p}: a network other than {TRAINED_SMALL} needs weights; the studies run weight-free predictors and the embedded network");
            }
        }
        Ok(())
    }

    pub fn views(&self, preset: Preset) -> usize {
        match preset {
            Preset::Block => self.block_views,
            Preset::Corridor => self.corridor_views,
        }
    }

    /// The scene of (preset, seed), simulated on first use.
    pub fn scene(&self, work: &Path, preset: Preset, seed: u64) -> Result<PathBuf> {
        let dir = work.join(format!("{}_s{seed}", preset.name()));
        if !dir.join("scene.json").is_file() {
            let views = self.views(preset);
            synth_scene(preset, seed, views, self.width, self.height, &dir)?;
        }
        Ok(dir)
    }
}

pub const TRAINED_SMALL: &str = "trained-small";

/// `reconstruct`'s options for `predictor` (every other option at its default; the embedded
/// network's files are written under `work`).
/// The DSM, orthophoto and COPC are not written: no metric of a study reads them.
pub fn predictor_options(predictor: &str, work: &Path) -> Result<RunOptions> {
    let mut run = if predictor == TRAINED_SMALL {
        small_network::run_options(&work.join("trained-small-network"))?
    } else {
        RunOptions {
            predictor: predictor.to_string(),
            // Every predictor of a study runs at the network's resolution, so that a row
            // differs from another by the predictor only.
            max_side: small_network::SIDE,
            ..flag_defaults()
        }
    };
    run.maps.no_rasters = true;
    run.maps.no_copc = true;
    Ok(run)
}

/// What one chunk's prediction cost.
#[derive(Clone, Copy, Debug)]
pub struct ChunkCost {
    /// Views in the chunk.
    pub views: usize,
    pub seconds: f64,
    /// The process's peak resident memory during the prediction above its resident memory
    /// before it, freed memory returned to the system first (activations and buffers; the
    /// weights were resident before). `None` where
    /// the peak cannot be reset (not Linux).
    pub peak_extra_bytes: Option<u64>,
}

/// A predictor with every `predict` call timed and its memory peak recorded. The studies run
/// one chunk at a time (`--workers 1`), so each peak is one chunk's.
struct Measured {
    inner: Box<dyn Predictor>,
    costs: Arc<Mutex<Vec<ChunkCost>>>,
}

impl Predictor for Measured {
    fn name(&self) -> String {
        self.inner.name()
    }

    fn capabilities(&self) -> Capabilities {
        self.inner.capabilities()
    }

    fn predict(&self, input: &ChunkInput) -> Result<ChunkPrediction, PredictError> {
        // Memory freed earlier but kept by the allocator would hide this call's allocations.
        release_freed_memory();
        let before = current_rss_bytes().filter(|_| reset_peak_rss());
        let started = Instant::now();
        let out = self.inner.predict(input);
        let seconds = started.elapsed().as_secs_f64();
        let peak_extra_bytes = before.and_then(|b| Some(peak_rss_bytes()?.saturating_sub(b)));
        self.costs
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(ChunkCost {
                views: input.views.len(),
                seconds,
                peak_extra_bytes,
            });
        out
    }
}

/// One scored reconstruction.
pub struct CaseResult {
    pub metrics: geoff3d_eval::Report,
    pub costs: Vec<ChunkCost>,
}

/// Reconstructs `scene` into `out` with the predictor measured, and scores it (eval's
/// defaults, seeded by the run seed).
pub fn run_case(
    scene: &Path,
    out: &Path,
    plan: &PlanOptions,
    run: &RunOptions,
) -> Result<CaseResult> {
    if run.workers != 1 {
        bail!("a study measures one chunk at a time (--workers 1)");
    }
    let mut prepared = prepare_run(scene, plan, run)?;
    let costs = Arc::new(Mutex::new(Vec::new()));
    prepared.predictor = Box::new(Measured {
        inner: prepared.predictor,
        costs: costs.clone(),
    });
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    reconstruct_with_progress(&prepared.request(out, OutputMode::Force))
        .with_context(|| format!("reconstructing {}", scene.display()))?;
    let opts = EvalOptions {
        seed: run.seed,
        ..Default::default()
    };
    let metrics = evaluate(run_input(out, scene, &opts)?, &opts)?;
    let costs = costs.lock().unwrap_or_else(|e| e.into_inner()).clone();
    Ok(CaseResult { metrics, costs })
}

/// One cell of a study: a scene, a seed, a predictor and a setting (its index).
pub struct Case<'a> {
    pub scene: &'a Path,
    /// The run's output directory.
    pub out: &'a Path,
    /// The study's working directory.
    pub work: &'a Path,
    pub seed: u64,
    pub predictor: &'a str,
    pub setting: usize,
}

/// Runs a study: for every scene preset, seed, predictor and setting, `measure` gives the
/// case's values (one per column); prints (and writes to `--out`) `title` and one table per
/// preset, rows labelled "predictor, setting", cells mean ± sd over the seeds.
pub fn run_study(
    study: &StudyArgs,
    title: &str,
    columns: &[&str],
    settings: &[String],
    mut measure: impl FnMut(&Case) -> Result<Vec<f64>>,
) -> Result<()> {
    study.check()?;
    let (work, _tmp) = work_dir(&study.work)?;
    let started = Instant::now();
    let mut text = format!(
        "{title}; mean ± sd over seeds {:?}; CPU: {}\n\n",
        study.seeds,
        cpu_model()
    );
    let cases = study.scenes.len() * study.seeds.len() * study.predictors.len() * settings.len();
    let mut done = 0usize;
    for preset_name in &study.scenes {
        let preset = Preset::parse(preset_name)?;
        // values[predictor][setting][column] over the seeds
        let mut values =
            vec![vec![vec![Vec::new(); columns.len()]; settings.len()]; study.predictors.len()];
        for &seed in &study.seeds {
            let scene = study.scene(&work, preset, seed)?;
            for (pi, predictor) in study.predictors.iter().enumerate() {
                for (si, setting) in settings.iter().enumerate() {
                    let out = work.join(format!("{}_s{seed}_p{pi}_c{si}", preset.name()));
                    let case = Case {
                        scene: &scene,
                        out: &out,
                        work: &work,
                        seed,
                        predictor,
                        setting: si,
                    };
                    let row = measure(&case).with_context(|| {
                        format!("{} seed {seed}: {predictor}, {setting}", preset.name())
                    })?;
                    for (ci, v) in row.into_iter().enumerate().take(columns.len()) {
                        values[pi][si][ci].push(v);
                    }
                    done += 1;
                    let elapsed = started.elapsed().as_secs_f64();
                    let eta = elapsed / done as f64 * (cases - done) as f64;
                    eprintln!(
                        "{} seed {seed}: {predictor}, {setting} done; {done}/{cases} runs, elapsed {}, ETA {}",
                        preset.name(),
                        human_duration(elapsed),
                        human_duration(eta)
                    );
                }
            }
        }
        let rows: Vec<(String, Vec<Vec<f64>>)> = study
            .predictors
            .iter()
            .zip(values)
            .flat_map(|(p, per_setting)| {
                settings
                    .iter()
                    .zip(per_setting)
                    .map(move |(s, v)| (format!("{p}, {s}"), v))
            })
            .collect();
        text.push_str(&format!(
            "### {} ({} views, {}×{})\n\n",
            preset.name(),
            study.views(preset),
            study.width,
            study.height
        ));
        text.push_str(&table("predictor, setting", columns, &rows));
        text.push('\n');
    }
    finish(text, started, &study.out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_network_without_weights_is_refused() {
        let args = StudyArgs {
            scenes: vec!["block".into()],
            seeds: vec![0, 1, 2],
            predictors: vec!["pi3x".into()],
            block_views: 10,
            corridor_views: 10,
            width: 64,
            height: 48,
            work: None,
            out: None,
        };
        assert!(args
            .check()
            .unwrap_err()
            .to_string()
            .contains("needs weights"));
    }
}
