//! `geoff3d run prepare|chunk|align|fuse|copc|finish|ortho`: a reconstruction in stages over one
//! run directory, for executors that spread the chunks over processes or machines (the Ray
//! executor in `python/geoff3d_ray`). `prepare` loads and plans the scene and writes the task
//! graph (`dag.json`), `chunk RUN ID…` predicts chunks whose dependencies are done, `align`
//! aligns them and cuts the fusion into bands, `fuse RUN BAND…` fuses bands, `copc RUN PART…`
//! codes parts of `points.copc.laz` from the fused bands, `finish RUN` does
//! the exports (`--ortho-bands B`: all but the orthophoto, whose parts `ortho RUN PART…`
//! colours and `ortho RUN` puts together). The outputs are byte-identical to `geoff3d reconstruct
//! --propagation-order level` with the same flags. Every step is atomic and can be retried.

use crate::commands::reconstruct::{
    prepare_run, reconstruct_with_progress, summary, with_run_progress, PropagationOrderArg,
    ReconstructArgs,
};
use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use geoff3d_slrf::run::levels::PropagationOrder;
use geoff3d_slrf::run::stage::{self, ChunkTask};
use geoff3d_slrf::run::stage_copc::{self, CopcTask};
use geoff3d_slrf::run::stage_fuse::{self, BandTask};
use geoff3d_slrf::run::stage_ortho::{self, PartTask};
use geoff3d_slrf::run::OutputMode;
use std::path::{Path, PathBuf};

#[derive(Subcommand, Debug)]
pub enum RunCommand {
    /// Load and plan SCENE into RUN (the `reconstruct` flags) and write RUN/dag.json: every
    /// chunk's breadth-first level and the chunks it depends on.
    Prepare(Box<ReconstructArgs>),
    /// Predict chunks of a prepared run (their dependencies must be done); a chunk already done
    /// is kept.
    Chunk(ChunkArgs),
    /// Align a prepared run whose chunks are all done and cut its fusion into bands of tile
    /// rows (RUN/fused/fusion.json), for `run fuse` tasks.
    Align(AlignArgs),
    /// Fuse bands of an aligned run (ids 0 … bands − 1, see RUN/fused/fusion.json); a band
    /// already fused is kept.
    Fuse(FuseArgs),
    /// Code parts of points.copc.laz from the fused bands (ids 0 … bands − 1: one part per
    /// fusion band, each a set of columns of the octree); `run finish` puts them together. A
    /// part already coded for the same bands is kept.
    Copc(CopcArgs),
    /// Alignment, fusion and exports of a prepared run whose chunks are all done (the bands
    /// `run fuse` made are used when all are there).
    Finish(FinishArgs),
    /// Colour parts of a finished run's orthophoto (`run finish --ortho-bands`; ids 0 …
    /// parts − 1, see RUN/maps/ortho.json); with no part, put them together into
    /// orthophoto.tif, colouring any part not done, and record it in report.json.
    Ortho(OrthoArgs),
}

#[derive(Args, Debug)]
pub struct ChunkArgs {
    /// Run directory made by `geoff3d run prepare`.
    pub run_dir: PathBuf,
    /// Chunk ids (see RUN/dag.json).
    #[arg(required = true)]
    pub ids: Vec<usize>,
}

#[derive(Args, Debug)]
pub struct AlignArgs {
    /// Run directory made by `geoff3d run prepare`.
    pub run_dir: PathBuf,
    /// Fusion bands to cut (about one per fusion task you can run at once) [default: one per
    /// 8 chunks].
    #[arg(long)]
    pub bands: Option<usize>,
}

#[derive(Args, Debug)]
pub struct FuseArgs {
    /// Run directory aligned by `geoff3d run align`.
    pub run_dir: PathBuf,
    /// Band ids (see RUN/fused/fusion.json).
    #[arg(required = true)]
    pub bands: Vec<usize>,
}

#[derive(Args, Debug)]
pub struct CopcArgs {
    /// Run directory whose bands `geoff3d run fuse` fused.
    pub run_dir: PathBuf,
    /// Part ids (0 … bands − 1).
    #[arg(required = true)]
    pub parts: Vec<usize>,
}

#[derive(Args, Debug)]
pub struct FinishArgs {
    /// Run directory made by `geoff3d run prepare`.
    pub run_dir: PathBuf,
    /// Leave the orthophoto to `geoff3d run ortho` tasks: its rows cut into at most this many
    /// parts of about equal work (RUN/maps/ortho.json) [default: made here].
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub ortho_bands: Option<u32>,
}

#[derive(Args, Debug)]
pub struct OrthoArgs {
    /// Run directory finished by `geoff3d run finish --ortho-bands`.
    pub run_dir: PathBuf,
    /// Part ids (see RUN/maps/ortho.json); none: assemble orthophoto.tif.
    pub parts: Vec<usize>,
}

/// The `reconstruct` flags `prepare` was given, parsed again by `chunk` and `finish`.
#[derive(Parser, Debug)]
struct Replay {
    #[command(flatten)]
    args: ReconstructArgs,
}

const STAGE_DIR: &str = "stage";
const ARGS_FILE: &str = "args.json";
const SCENE_FILE: &str = "scene.json";
const PLAN_FILE: &str = "plan.json";

pub fn run(cmd: RunCommand) -> Result<()> {
    match cmd {
        RunCommand::Prepare(args) => prepare(*args),
        RunCommand::Chunk(a) => chunk(&a.run_dir, &a.ids),
        RunCommand::Align(a) => align(&a.run_dir, a.bands),
        RunCommand::Fuse(a) => fuse(&a.run_dir, &a.bands),
        RunCommand::Copc(a) => copc(&a.run_dir, &a.parts),
        RunCommand::Finish(a) => finish(&a.run_dir, a.ortho_bands.map(|b| b as usize)),
        RunCommand::Ortho(a) => ortho(&a.run_dir, &a.parts),
    }
}

fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    let text = serde_json::to_string(value)? + "\n";
    geoff3d_io::atomic::write_atomic(path, text.as_bytes())?;
    Ok(())
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).with_context(|| {
        format!(
            "{}: not a prepared run (`geoff3d run prepare` first)",
            path.display()
        )
    })?;
    serde_json::from_str(&text).with_context(|| format!("{}: not readable", path.display()))
}

fn prepare(mut args: ReconstructArgs) -> Result<()> {
    if args.run.propagation_order == PropagationOrderArg::Sequential
        && std::env::args().any(|a| a.starts_with("--propagation-order"))
    {
        bail!("a staged run uses --propagation-order level (chunks of one level run in any order)");
    }
    args.run.propagation_order = PropagationOrderArg::Level;
    // What `chunk` and `finish` parse again: the flags as given, with the level rule.
    let mut replay: Vec<String> = std::env::args()
        .skip_while(|a| a != "prepare")
        .skip(1)
        .collect();
    replay.extend(["--propagation-order".into(), "level".into()]);
    let prepared = prepare_run(&args.scene, &args.plan, &args.run)?;
    let out = &args.out;
    let mode = args.mode();
    std::fs::create_dir_all(out.join(STAGE_DIR))
        .with_context(|| format!("cannot create {}", out.display()))?;
    let req = prepared.request(out, mode);
    let dag = stage::prepare(&req)?;
    let dir = out.join(STAGE_DIR);
    write_json(&dir.join(SCENE_FILE), &prepared.scene)?;
    write_json(&dir.join(PLAN_FILE), &prepared.plan)?;
    write_json(
        &dir.join(ARGS_FILE),
        &serde_json::json!({ "args": replay, "extra": prepared.extra }),
    )?;
    println!(
        "prepared {}: {} chunks in {} levels ({} views); next: geoff3d run chunk {} ID… \
         (a chunk after the chunks it depends on, see {}), then geoff3d run finish {}",
        out.display(),
        dag.chunks.len(),
        dag.levels,
        prepared.scene.used_views().count(),
        out.display(),
        out.join(stage::DAG_FILE).display(),
        out.display()
    );
    Ok(())
}

/// The prepared run of `run_dir`: its scene, plan, predictor and settings as `prepare` made
/// them.
struct Staged {
    scene: geoff3d_io::Scene,
    plan: geoff3d_slrf::plan::Plan,
    predictor: Box<dyn geoff3d_core::predictor::Predictor>,
    settings: geoff3d_slrf::run::RunSettings,
    extra: serde_json::Map<String, serde_json::Value>,
}

fn load(run_dir: &Path) -> Result<Staged> {
    let dir = run_dir.join(STAGE_DIR);
    let recorded: serde_json::Value = read_json(&dir.join(ARGS_FILE))?;
    let flags: Vec<String> = serde_json::from_value(recorded["args"].clone())
        .with_context(|| format!("{}: no flags", dir.join(ARGS_FILE).display()))?;
    let replay = Replay::try_parse_from(std::iter::once("geoff3d run".to_string()).chain(flags))
        .with_context(|| format!("{}: the recorded flags", dir.join(ARGS_FILE).display()))?;
    let scene: geoff3d_io::Scene = read_json(&dir.join(SCENE_FILE))?;
    let plan = read_json(&dir.join(PLAN_FILE))?;
    let predictor = replay
        .args
        .run
        .predictor(&scene, replay.args.plan.max_views)?;
    let mut settings = replay.args.run.settings()?;
    settings.propagation_order = PropagationOrder::Level;
    let extra = serde_json::from_value(recorded["extra"].clone()).unwrap_or_default();
    Ok(Staged {
        scene,
        plan,
        predictor,
        settings,
        extra,
    })
}

impl Staged {
    fn request<'a>(&'a self, out: &'a Path) -> geoff3d_slrf::run::RunRequest<'a> {
        geoff3d_slrf::run::RunRequest {
            scene: &self.scene,
            plan: &self.plan,
            predictor: self.predictor.as_ref(),
            settings: &self.settings,
            out,
            mode: OutputMode::Resume,
            timings_before: vec![],
            report_extra: self.extra.clone(),
            ortho_tasks: None,
        }
    }
}

fn chunk(run_dir: &Path, ids: &[usize]) -> Result<()> {
    let staged = load(run_dir)?;
    let req = staged.request(run_dir);
    for &id in ids {
        match stage::chunk(&req, id)? {
            ChunkTask::Predicted { seconds } => {
                println!("chunk {id}: predicted ({seconds:.1} s in the predictor)")
            }
            ChunkTask::Kept => println!("chunk {id}: already done, kept"),
        }
    }
    Ok(())
}

/// Refuses a run with chunks not done yet, naming them.
fn all_chunks_done(req: &geoff3d_slrf::run::RunRequest, run_dir: &Path) -> Result<()> {
    let missing = stage::missing_chunks(req);
    if !missing.is_empty() {
        let list: Vec<String> = missing.iter().take(20).map(|k| k.to_string()).collect();
        bail!(
            "{}: {} chunks not done yet ({}{}); run `geoff3d run chunk {} ID…` for them",
            run_dir.display(),
            missing.len(),
            list.join(", "),
            if missing.len() > 20 { ", …" } else { "" },
            run_dir.display()
        );
    }
    Ok(())
}

fn align(run_dir: &Path, bands: Option<usize>) -> Result<()> {
    let staged = load(run_dir)?;
    let req = staged.request(run_dir);
    all_chunks_done(&req, run_dir)?;
    let plan = with_run_progress(|p| stage_fuse::align(&req, bands, p))?;
    println!(
        "aligned {}: fusion in {} bands (RUN/fused/{}); next: geoff3d run fuse {} BAND… \
         (any order), then geoff3d run finish {}",
        run_dir.display(),
        plan.bands.len(),
        stage_fuse::BANDS_FILE,
        run_dir.display(),
        run_dir.display()
    );
    Ok(())
}

fn fuse(run_dir: &Path, bands: &[usize]) -> Result<()> {
    let staged = load(run_dir)?;
    let req = staged.request(run_dir);
    for &b in bands {
        match stage_fuse::fuse(&req, b)? {
            BandTask::Fused { points, chunks } => {
                println!("band {b}: {points} points fused from {chunks} chunks")
            }
            BandTask::Kept => println!("band {b}: already fused, kept"),
        }
    }
    Ok(())
}

fn copc(run_dir: &Path, parts: &[usize]) -> Result<()> {
    let staged = load(run_dir)?;
    let req = staged.request(run_dir);
    for &k in parts {
        match stage_copc::copc_part(&req, k)? {
            CopcTask::Coded { points, columns } => {
                println!("COPC part {k}: {points} points in {columns} columns coded")
            }
            CopcTask::Kept => println!("COPC part {k}: already coded, kept"),
            CopcTask::NotWanted(why) => println!("COPC part {k}: nothing to code: {why}"),
        }
    }
    Ok(())
}

fn finish(run_dir: &Path, ortho_bands: Option<usize>) -> Result<()> {
    let staged = load(run_dir)?;
    let mut req = staged.request(run_dir);
    req.ortho_tasks = ortho_bands;
    all_chunks_done(&req, run_dir)?;
    let report = reconstruct_with_progress(&req)?;
    print!("{}", summary(&report, run_dir));
    Ok(())
}

fn ortho(run_dir: &Path, parts: &[usize]) -> Result<()> {
    let staged = load(run_dir)?;
    let req = staged.request(run_dir);
    for &p in parts {
        match stage_ortho::colour_part(&req, p)? {
            PartTask::Coloured { rows, views } => println!(
                "orthophoto part {p}: rows {}..{} coloured from {views} views",
                rows.start, rows.end
            ),
            PartTask::Kept => println!("orthophoto part {p}: already coloured, kept"),
        }
    }
    if !parts.is_empty() {
        return Ok(());
    }
    let done = stage_ortho::assemble(&req)?;
    for n in &done.notes {
        eprintln!("note: {n}");
    }
    let Some(ortho) = done.ortho else {
        bail!("no orthophoto written (report.json says why)");
    };
    println!(
        "{} ({} of {} parts from tasks)",
        crate::commands::export::describe_ortho(run_dir, &ortho),
        done.from_tasks,
        done.parts
    );
    Ok(())
}
