//! `geoff3d reconstruct`: plan a scene and run SLRF end to end with a predictor (the
//! simulated one on scenes with ground truth, or a network with weights), writing the outputs
//! of DESIGN.md into `--out`.

use crate::commands::plan::{
    load_scene_with_progress, plan_with_progress, report_exclusions_if_unplannable, PlanOptions,
};
use crate::progress;
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use geoff3d_core::predictor::Predictor;
use geoff3d_io::Scene;
use geoff3d_slrf::align::estimate::Estimator;
use geoff3d_slrf::fuse::VoxelKeep;
use geoff3d_slrf::perturb::{drop_rotation_priors, perturb_priors, PerturbMode, PerturbSettings};
use geoff3d_slrf::run::levels::PropagationOrder;
use geoff3d_slrf::run::report::RunReport;
use geoff3d_slrf::run::{reconstruct, AlignChoice, OutputMode, Progress, RunRequest, RunSettings};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum AlignArg {
    /// GA-Sim per chunk and globally, GA-Rigid between chunks (gravity preserving).
    Ga,
    /// Umeyama Sim(3) everywhere (baseline).
    Sim3,
    /// No alignment: the predictor's output as it is.
    None,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum EdgeAlignArg {
    GaRigid,
    Rigid,
    Sim3,
    None,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum PropagationOrderArg {
    Sequential,
    Level,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum PerturbArg {
    /// Noise on the priors as in the paper, yaw about each camera's centre.
    Paper,
    /// As the reference implementation (yaw about the world origin).
    PaperReference,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum KeepArg {
    MostConfident,
    WeightedMean,
}

/// Options of a run (shared with `demo` and the benchmarks).
#[derive(Args, Clone, Debug)]
pub struct RunOptions {
    /// Predictor: `simulated[:anchored|free|PROFILE.toml]` (needs GT cams/ + depth/),
    /// `ground-plane[:HEIGHT]` (the naive baseline: cameras at their priors, depth to the
    /// planner's ground plane), `geoff3d`, `pi3x`, `pi3` or `vggt` (need --weights).
    #[arg(long, default_value = "simulated")]
    pub predictor: String,
    /// Network weights (.safetensors or .pth).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Network configuration: a preset name or a config.json [default: the variant's preset].
    #[arg(long)]
    pub model_config: Option<String>,
    /// Device of the network: cpu, or cuda (builds with the `cuda` feature).
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Number format of the network's matrix products: f32, bf16 or f16 [default: f32 on the
    /// CPU, bf16 on cuda, as the reference autocasts].
    #[arg(long, value_parser = parse_dtype)]
    pub dtype: Option<geoff3d_model::Precision>,
    /// Alignment estimators [default: ga; sim3 for --predictor vggt, whose frame is its first
    /// camera's with no gravity in it].
    #[arg(long, value_enum)]
    pub align: Option<AlignArg>,
    /// Override the estimator between chunks [default: from --align].
    #[arg(long, value_enum)]
    pub edge_align: Option<EdgeAlignArg>,
    /// Turn the depth-prior propagation between chunks off.
    #[arg(long)]
    pub no_propagation: bool,
    /// Which earlier chunks give a chunk its depth priors: every chunk before it
    /// (`sequential`), or the chunks of earlier breadth-first levels from the centre (`level`,
    /// which lets --workers run a level's chunks at once).
    #[arg(long, value_enum, default_value_t = PropagationOrderArg::Sequential)]
    pub propagation_order: PropagationOrderArg,
    /// Chunks of one level predicted at once (with --propagation-order level); the outputs
    /// are byte-identical for every value.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
    pub workers: u64,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Perturb the priors (benchmarks whose priors are exact).
    #[arg(long, value_enum)]
    pub perturb: Option<PerturbArg>,
    /// Multiply every σ and clip of --perturb by this factor (the prior-robustness study).
    #[arg(long, default_value_t = 1.0, requires = "perturb", value_parser = positive_factor)]
    pub perturb_scale: f64,
    /// Use no rotation priors (as for a survey without usable IMU attitudes): the planner
    /// assumes nadir cameras of unknown heading, the network receives translation priors only.
    #[arg(long)]
    pub no_rotation_priors: bool,
    /// Voxel edge of the fusion in metres, or `auto` (2× the median ground sampling distance
    /// of the working resolution, so the cloud's density follows the imagery).
    #[arg(long, default_value = "auto")]
    pub voxel: String,
    /// What a voxel keeps.
    #[arg(long, value_enum, default_value = "most-confident")]
    pub voxel_keep: KeepArg,
    /// Random cap on the fused cloud (previews); at least 1.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub max_points: Option<u64>,
    /// Longest side of the working resolution (rounded down to multiples of 14).
    #[arg(long, default_value_t = 518)]
    pub max_side: u32,
    #[command(flatten)]
    pub maps: super::export::MapOptions,
}

#[derive(Args, Debug)]
pub struct ReconstructArgs {
    /// Scene directory (images/ + cams/ + depth/ + priors.csv + scene.json) or a folder of
    /// drone JPEGs.
    pub scene: PathBuf,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub plan: PlanOptions,
    #[command(flatten)]
    pub run: RunOptions,
    /// Continue an interrupted run from OUT/chunks/.
    #[arg(long, conflicts_with = "force")]
    pub resume: bool,
    /// Replace a previous run in OUT.
    #[arg(long)]
    pub force: bool,
}

impl RunOptions {
    /// `--align`, or the predictor's default: full Sim(3) for VGGT (as the paper's "VGGT +
    /// SLRF" baseline), the gravity-preserving estimators otherwise.
    pub fn align_or_default(&self) -> AlignArg {
        match self.align {
            Some(a) => a,
            None if self.predictor == "vggt" => AlignArg::Sim3,
            None => AlignArg::Ga,
        }
    }

    pub fn settings(&self) -> Result<RunSettings> {
        let align = match self.align_or_default() {
            AlignArg::Ga => AlignChoice::Ga,
            AlignArg::Sim3 => AlignChoice::Sim3,
            AlignArg::None => AlignChoice::None,
        };
        let mut s = RunSettings::with_align(align, self.seed);
        if let Some(e) = self.edge_align {
            s.edge = match e {
                EdgeAlignArg::GaRigid => Estimator::GaRigid,
                EdgeAlignArg::Rigid => Estimator::Rigid,
                EdgeAlignArg::Sim3 => Estimator::Sim3,
                EdgeAlignArg::None => Estimator::None,
            };
        }
        s.propagation = !self.no_propagation;
        s.propagation_order = match self.propagation_order {
            PropagationOrderArg::Sequential => PropagationOrder::Sequential,
            PropagationOrderArg::Level => PropagationOrder::Level,
        };
        if self.workers > 1 && s.propagation_order == PropagationOrder::Sequential {
            bail!("--workers {} needs --propagation-order level (sequential propagation runs one chunk at a time)", self.workers);
        }
        s.workers = self.workers as usize;
        s.max_side = self.max_side;
        if self.max_side < 14 {
            bail!("--max-side must be at least 14 (one patch)");
        }
        s.fusion.voxel = match self.voxel.as_str() {
            "auto" => None,
            v => {
                let x: f64 = v
                    .parse()
                    .with_context(|| format!("--voxel {v:?}: expected metres or `auto`"))?;
                if !(x > 0.0 && x.is_finite()) {
                    bail!("--voxel must be a positive number of metres or `auto`");
                }
                Some(x)
            }
        };
        s.fusion.keep = match self.voxel_keep {
            KeepArg::MostConfident => VoxelKeep::MostConfident,
            KeepArg::WeightedMean => VoxelKeep::WeightedMean,
        };
        s.fusion.max_points = self.max_points.map(|m| m as usize);
        s.maps = self.maps.settings();
        s.copc = !self.maps.no_copc;
        Ok(s)
    }

    /// Build the predictor named by `--predictor`, for chunks of at most `max_views` views.
    pub fn predictor(&self, scene: &Scene, max_views: usize) -> Result<Box<dyn Predictor>> {
        let (name, arg) = match self.predictor.split_once(':') {
            Some((n, a)) => (n, Some(a)),
            None => (self.predictor.as_str(), None),
        };
        match name {
            "simulated" => {
                let spec = arg.unwrap_or("anchored");
                let profile = geoff3d_synth::profile::Profile::load(spec)
                    .with_context(|| format!("--predictor simulated:{spec}"))?;
                let p = geoff3d_synth::simulated::SimulatedPredictor::new(scene, profile).map_err(
                    |e| match e {
                        geoff3d_synth::SynthError::MissingGroundTruth { name, message } => {
                            anyhow::anyhow!(
                                "the simulated predictor replays a scene's ground truth (cams/ and depth/ for \
                                 every view), and {} has none (view {name}: {message}); for real images use \
                                 --predictor geoff3d --weights FILE",
                                scene.root.display()
                            )
                        }
                        other => other.into(),
                    },
                )?;
                Ok(Box::new(p))
            }
            "ground-plane" => {
                let ground = match arg {
                    Some(h) => h
                        .parse::<f64>()
                        .ok()
                        .filter(|h| h.is_finite())
                        .with_context(|| {
                            format!("--predictor ground-plane:{h}: expected a height in metres")
                        })?,
                    None => geoff3d_slrf::plan::ground_height(scene, None).value,
                };
                Ok(Box::new(geoff3d_slrf::ground_plane::GroundPlanePredictor {
                    ground,
                }))
            }
            "geoff3d" | "pi3x" | "pi3" => {
                let Some(w) = &self.weights else {
                    bail!("--predictor {name} needs --weights FILE (.safetensors or .pth); no weights are bundled")
                };
                let variant =
                    geoff3d_model::Variant::from_model_name(name).expect("known variant name");
                let config = self
                    .model_config
                    .as_deref()
                    .map(geoff3d_model::ModelConfig::from_preset_or_file)
                    .transpose()?;
                let given_config = config.is_some();
                geoff3d_model::predictor::load_predictor(
                    variant,
                    w,
                    config,
                    &self.device,
                    self.dtype,
                    max_views,
                )
                .map_err(|e| with_config_hint(e, name, given_config))
            }
            "vggt" => {
                let Some(w) = &self.weights else {
                    bail!("--predictor vggt needs --weights FILE (the released model.safetensors or model.pt); no weights are bundled")
                };
                let config = self
                    .model_config
                    .as_deref()
                    .map(geoff3d_model::vggt::VggtConfig::from_preset_or_file)
                    .transpose()?;
                let given_config = config.is_some();
                geoff3d_model::vggt::predictor::load_vggt_predictor(
                    w,
                    config,
                    &self.device,
                    self.dtype,
                    max_views,
                )
                .map_err(|e| with_config_hint(e, name, given_config))
            }
            other => {
                bail!("unknown predictor {other:?}: use simulated[:PROFILE], ground-plane[:HEIGHT], geoff3d, pi3x, pi3 or vggt")
            }
        }
    }
}

/// A network that does not load, with the flag to try when the weights may be of a smaller
/// configuration than the full preset.
fn with_config_hint(e: geoff3d_model::ModelError, name: &str, given_config: bool) -> anyhow::Error {
    let hint = match &e {
        geoff3d_model::ModelError::Weights { .. } if !given_config => format!(
            "; the weights do not fit the full-size {name} network: if they are of a smaller \
             configuration (a test fixture, a small trained network), pass its config with \
             --model-config CONFIG.json"
        ),
        _ => String::new(),
    };
    anyhow::anyhow!("{e}{hint}")
}

/// A scene loaded, perturbed, checked and planned for a run, with its predictor and settings:
/// everything before the run itself (shared by `reconstruct` and the staged `run` commands).
pub struct PreparedRun {
    pub scene: Scene,
    pub plan: geoff3d_slrf::plan::Plan,
    pub predictor: Box<dyn Predictor>,
    pub settings: RunSettings,
    pub extra: serde_json::Map<String, serde_json::Value>,
    pub timings_before: Vec<(String, f64)>,
}

impl PreparedRun {
    pub fn request<'a>(&'a self, out: &'a Path, mode: OutputMode) -> RunRequest<'a> {
        RunRequest {
            scene: &self.scene,
            plan: &self.plan,
            predictor: self.predictor.as_ref(),
            settings: &self.settings,
            out,
            mode,
            timings_before: self.timings_before.clone(),
            report_extra: self.extra.clone(),
            ortho_tasks: None,
        }
    }
}

/// Load, optionally perturb, check the images and plan.
pub fn prepare_run(
    scene_path: &Path,
    plan_opts: &PlanOptions,
    run: &RunOptions,
) -> Result<PreparedRun> {
    let t0 = Instant::now();
    let mut scene = load_scene_with_progress(scene_path, plan_opts)?;
    let t_load = t0.elapsed().as_secs_f64();
    report_exclusions_if_unplannable(&scene);
    let settings = run.settings()?;
    let mut extra = serde_json::Map::new();
    if let Some(p) = run.perturb {
        let mode = match p {
            PerturbArg::Paper => PerturbMode::Paper,
            PerturbArg::PaperReference => PerturbMode::PaperReference,
        };
        let noise = PerturbSettings::default().scaled(run.perturb_scale);
        let summary = perturb_priors(&mut scene, mode, &noise, settings.seed);
        extra.insert("perturbation".into(), serde_json::to_value(summary)?);
    }
    if run.no_rotation_priors {
        let dropped = drop_rotation_priors(&mut scene);
        extra.insert(
            "rotation_priors_dropped".into(),
            serde_json::json!({ "views": dropped }),
        );
    }
    let predictor = run.predictor(&scene, plan_opts.max_views)?;
    if predictor.capabilities().needs_images {
        exclude_undecodable_with_progress(&mut scene);
    }
    let t1 = Instant::now();
    let plan = plan_with_progress(&scene, &plan_opts.settings())?;
    let t_plan = t1.elapsed().as_secs_f64();
    extra.insert(
        "scene".into(),
        serde_json::json!({ "path": scene_path.display().to_string(), "kind": scene.kind }),
    );
    Ok(PreparedRun {
        scene,
        plan,
        predictor,
        settings,
        extra,
        timings_before: vec![
            ("load_scene".into(), t_load),
            ("plan_with_footprints".into(), t_plan),
        ],
    })
}

/// Load, optionally perturb, plan and reconstruct; returns the report.
pub fn reconstruct_scene(
    scene_path: &Path,
    out: &Path,
    plan_opts: &PlanOptions,
    run: &RunOptions,
    mode: OutputMode,
) -> Result<RunReport> {
    let prepared = prepare_run(scene_path, plan_opts, run)?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let req = prepared.request(out, mode);
    let report = reconstruct_with_progress(&req)
        .with_context(|| format!("reconstructing {}", scene_path.display()))?;
    Ok(report)
}

/// `reconstruct` with the stage progress bars.
pub fn reconstruct_with_progress(req: &RunRequest) -> Result<RunReport, geoff3d_slrf::SlrfError> {
    with_run_progress(|p| reconstruct(req, p))
}

/// Runs `work` with the stage and chunk progress of a reconstruction shown.
pub fn with_run_progress<T>(work: impl FnOnce(&(dyn Fn(&Progress) + Sync)) -> T) -> T {
    let stages = progress::Stages::default();
    let on_progress = |p: &Progress| match p {
        Progress::Stage(s) => {
            let unit = if *s == "inference" { "chunks" } else { "" };
            stages.start(s, unit, 0)
        }
        Progress::Chunk {
            done,
            total,
            views_done,
            views_total,
            ..
        } => stages.update(
            *done as u64,
            *total as u64,
            Some(&format!("{views_done}/{views_total} chunk views")),
        ),
    };
    let result = work(&on_progress);
    stages.finish();
    result
}

/// Decode every used image once and exclude those that cannot be decoded or hold no picture
/// (all one colour), so a corrupt file is reported as an exclusion instead of failing a chunk.
fn exclude_undecodable_with_progress(scene: &mut Scene) {
    let stage = progress::Stage::new("decoding", "images", 0);
    let excluded = geoff3d_slrf::run::decode_check::exclude_undecodable(scene, &|done, total| {
        stage.update(done as u64, total as u64)
    });
    stage.finish();
    if excluded > 0 {
        eprintln!("warning: {excluded} images cannot be used as pictures and are excluded (reasons below)");
    }
}

/// Seconds for a summary: never "-0.0".
fn secs(x: f64) -> f64 {
    if x.abs() < 0.05 {
        0.0
    } else {
        x
    }
}

/// Excluded views listed by name in the summary (all of them are in report.json).
const EXCLUSIONS_SHOWN: usize = 20;

/// A short human summary of a run.
pub fn summary(r: &RunReport, out: &Path) -> String {
    let c = &r.counts;
    let t = &r.timings_s;
    let mut s = format!(
        "predictor {} ({}), pipeline {:?}, seed {}\n\
         views: {} used, {} excluded; chunks: {} ({} predicted, {} resumed, {} failed)\n\
         fused {} points (voxel {:.3} m) from {} confident core pixels; {} cameras\n\
         time: inference {:.1} s (predictor {:.1} s), alignment {:.1} s, fusion {:.1} s, export {:.1} s, COPC {:.1} s, maps {:.1} s (DSM {:.1} s)",
        r.predictor,
        if r.predictor.starts_with("simulated") { "a simulation from the scene's ground truth" } else { "network" },
        r.pipeline,
        r.seed,
        c.views_used,
        c.views_excluded,
        c.chunks,
        c.chunks_predicted,
        c.chunks_resumed,
        c.chunks_failed,
        c.points,
        r.voxel_m,
        c.fused_input_points,
        c.cameras_written,
        secs(t.inference),
        secs(t.predictor),
        secs(t.alignment),
        secs(t.fusion),
        secs(t.export),
        secs(t.copc),
        secs(t.dsm + t.orthophoto),
        secs(t.dsm),
    );
    if let Some(b) = r.peak_rss_bytes {
        s.push_str(&format!(
            "; peak RSS {:.2} GiB",
            b as f64 / (1u64 << 30) as f64
        ));
    }
    for (i, e) in r.excluded_views.iter().enumerate() {
        if i == EXCLUSIONS_SHOWN {
            s.push_str(&format!(
                "\n… and {} more excluded views (see report.json)",
                r.excluded_views.len() - EXCLUSIONS_SHOWN
            ));
            break;
        }
        s.push_str(&format!("\nexcluded {}: {}", e.name, e.reason));
    }
    for f in &r.failed_chunks {
        s.push_str(&format!(
            "\nfailed chunk {} ({}): {}",
            f.id,
            f.key,
            f.error.as_deref().unwrap_or("")
        ));
    }
    for n in &r.notes {
        s.push_str(&format!("\nnote: {n}"));
    }
    if let Some(c) = &r.outputs.copc {
        s.push_str(&format!("\n{}", super::export::describe_copc(out, c)));
    }
    if let Some(d) = &r.outputs.dsm {
        s.push_str(&format!("\n{}", super::export::describe(out, d)));
    }
    if let Some(o) = &r.outputs.ortho {
        s.push_str(&format!("\n{}", super::export::describe_ortho(out, o)));
    }
    s.push_str(&format!(
        "\nwrote {} into {}\n",
        r.outputs.files.join(", "),
        out.display()
    ));
    s
}

/// The command line that resumes this run: the same arguments with `--resume` instead of
/// `--force` (quoted for a POSIX shell where needed).
pub fn resume_command(args: &[String]) -> String {
    let quote = |a: &str| {
        if !a.is_empty()
            && a.chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_./:=,+@%".contains(c))
        {
            a.to_string()
        } else {
            format!("'{}'", a.replace('\'', "'\\''"))
        }
    };
    let mut out: Vec<String> = args
        .iter()
        .filter(|a| a.as_str() != "--force")
        .map(|a| quote(a))
        .collect();
    if !args.iter().any(|a| a == "--resume") {
        out.push("--resume".into());
    }
    out.join(" ")
}

/// On Ctrl-C: chunk artifacts are written atomically, so everything finished so far is kept;
/// say so, and how to continue, then stop with the conventional status 130.
fn on_interrupt_say_how_to_resume(out: &Path) {
    let argv: Vec<String> = std::env::args().collect();
    let command = resume_command(&argv);
    let chunks = out.join("chunks");
    let _ = ctrlc::set_handler(move || {
        eprintln!(
            "\ninterrupted: the chunks finished so far are kept in {}; resume the run with:\n  {command}",
            chunks.display()
        );
        std::process::exit(130);
    });
}

impl ReconstructArgs {
    /// What to do with an existing run in OUT (--resume, --force, or refuse).
    pub fn mode(&self) -> OutputMode {
        if self.resume {
            OutputMode::Resume
        } else if self.force {
            OutputMode::Force
        } else {
            OutputMode::Fresh
        }
    }
}

pub fn run(args: ReconstructArgs) -> Result<()> {
    on_interrupt_say_how_to_resume(&args.out);
    let mode = args.mode();
    let report = reconstruct_scene(&args.scene, &args.out, &args.plan, &args.run, mode)?;
    print!("{}", summary(&report, &args.out));
    Ok(())
}

/// `--perturb-scale`: a finite factor above zero.
fn positive_factor(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("{s:?} is not a factor above zero")),
    }
}

/// `--dtype`: f32, bf16 or f16.
pub fn parse_dtype(s: &str) -> Result<geoff3d_model::Precision, String> {
    s.parse()
        .map_err(|e: geoff3d_model::ModelError| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resume_command_swaps_force_for_resume_and_quotes() {
        let a: Vec<String> = [
            "geoff3d",
            "reconstruct",
            "my scene",
            "--out",
            "o",
            "--force",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        assert_eq!(
            resume_command(&a),
            "geoff3d reconstruct 'my scene' --out o --resume"
        );
        let b: Vec<String> = ["geoff3d", "reconstruct", "s", "--resume"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        assert_eq!(resume_command(&b), "geoff3d reconstruct s --resume");
    }
}
