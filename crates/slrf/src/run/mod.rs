//! The SLRF run (DESIGN.md data flow): inference over the planned chunks, leaf anchoring,
//! hierarchical post-alignment, final global alignment, streaming fusion, outputs and report.
//! Every stage reads what the previous one wrote to `OUT/chunks/`, so a run that resumes from
//! the artifacts produces byte-identical outputs.

mod aligned_record;
pub mod decode_check;
pub mod depth_cache;
pub mod fusion;
pub mod infer;
pub mod levels;
pub mod memory;
pub mod normalise;
pub mod outputs;
pub mod pipeline;
pub mod report;
pub mod run_cloud;
pub mod stage;
pub mod stage_copc;
pub mod stage_fuse;
pub mod stage_ortho;
pub mod store;

use crate::align::correspondences::CorrespondenceSettings;
use crate::align::estimate::{Estimate, Estimator};
use crate::align::hierarchy::{chain_merge_steps, tree_merge_steps};
use crate::align::{global_align, post_align, ChunkViewRef, EdgeRecord, PostAlignSettings};
use crate::error::SlrfError;
use crate::fuse::FusionSettings;
use crate::plan::{Pipeline, Plan};
use geoff3d_core::depth_map::CONFIDENCE_DROP;
use geoff3d_core::predictor::Predictor;
use geoff3d_core::Sim3;
use geoff3d_io::run_alignment::{write_run_alignment, ChunkAlignment, RunAlignment};
use geoff3d_io::Scene;
use infer::{run_chunks, ChunkOutcome, ChunkStatus, InferContext};
use report::{RunReport, Timings};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;
use store::ChunkStore;

/// The `--align` choice: which estimators the leaf, post- and global alignments use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AlignChoice {
    /// GA-Sim per chunk and globally, GA-Rigid between chunks (the paper's SLRF).
    #[default]
    Ga,
    /// Umeyama Sim(3) everywhere (the baseline).
    Sim3,
    /// No alignment at all: the predictor's output as it is.
    None,
}

impl AlignChoice {
    pub fn estimators(self) -> (Estimator, Estimator, Estimator) {
        match self {
            AlignChoice::Ga => (Estimator::GaSim, Estimator::GaRigid, Estimator::GaSim),
            AlignChoice::Sim3 => (Estimator::Sim3, Estimator::Sim3, Estimator::Sim3),
            AlignChoice::None => (Estimator::None, Estimator::None, Estimator::None),
        }
    }
}

/// Settings of a run (recorded in the report; the ones that shape predictions are part of the
/// fingerprint that `--resume` checks).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSettings {
    pub seed: u64,
    pub leaf: Estimator,
    pub edge: Estimator,
    pub global: Estimator,
    /// Depth-prior propagation through the cache.
    pub propagation: bool,
    /// Which earlier chunks a chunk takes depth priors from (sequential, or by level).
    #[serde(default)]
    pub propagation_order: levels::PropagationOrder,
    /// Chunks of one level predicted at once (level order only). Not part of the run's
    /// identity: the outputs are the same for every value.
    #[serde(skip)]
    pub workers: usize,
    pub confidence_drop: f64,
    /// Longest side of the working resolution.
    pub max_side: u32,
    pub correspondences: CorrespondenceSettings,
    pub fusion: FusionSettings,
    /// Points written to COLMAP's points3D.txt (a seeded subsample of the fused cloud).
    pub colmap_max_points: usize,
    /// The maps (DSM) of georeferenced runs; `None`: no rasters.
    #[serde(default)]
    pub maps: Option<crate::maps::MapSettings>,
    /// Write points.copc.laz beside points.laz (georeferenced runs).
    #[serde(default = "yes")]
    pub copc: bool,
}

fn yes() -> bool {
    true
}

impl Default for RunSettings {
    fn default() -> Self {
        Self::with_align(AlignChoice::Ga, 0)
    }
}

impl RunSettings {
    pub fn with_align(align: AlignChoice, seed: u64) -> Self {
        let (leaf, edge, global) = align.estimators();
        RunSettings {
            seed,
            leaf,
            edge,
            global,
            propagation: true,
            propagation_order: levels::PropagationOrder::default(),
            workers: 1,
            confidence_drop: CONFIDENCE_DROP,
            max_side: 518,
            correspondences: CorrespondenceSettings::default(),
            fusion: FusionSettings::default(),
            colmap_max_points: 100_000,
            maps: Some(crate::maps::MapSettings::default()),
            copc: true,
        }
    }
}

/// Progress events for a bar.
#[derive(Clone, Debug)]
pub enum Progress {
    Stage(&'static str),
    Chunk {
        done: usize,
        total: usize,
        views_done: usize,
        views_total: usize,
        failed: bool,
    },
}

/// How to treat an output directory that already holds a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutputMode {
    /// Refuse a directory that holds another run.
    Fresh,
    /// Continue from the artifacts of the same run.
    Resume,
    /// Delete what a previous run left and start again.
    Force,
}

const MANIFEST: &str = "manifest.json";

#[derive(Serialize, Deserialize)]
struct Manifest {
    generator: String,
    fingerprint: String,
    predictor: String,
    chunks: usize,
}

/// FNV-1a 64 of the JSON of everything that shapes the chunk predictions.
pub fn fingerprint(plan: &Plan, predictor: &str, s: &RunSettings) -> String {
    let mut key = serde_json::json!({
        "plan": plan,
        "predictor": predictor,
        "seed": s.seed,
        "leaf": s.leaf,
        "propagation": s.propagation,
        "confidence_drop": s.confidence_drop,
        "max_side": s.max_side,
        "artifact_version": geoff3d_io::chunk_artifact::ARTIFACT_VERSION,
    });
    // Chunks predicted by another propagation rule took other priors; the sequential rule
    // keeps the fingerprints runs had before the level rule existed.
    if s.propagation && s.propagation_order == levels::PropagationOrder::Level {
        key["propagation_order"] = "level".into();
    }
    let h = geoff3d_core::hash::fnv1a64(key.to_string().bytes());
    format!("{h:016x}")
}

/// Files of a run in an output directory (removed by `--force`).
const RUN_FILES: [&str; 9] = [
    "points.ply",
    "points.laz",
    "cameras.json",
    "plan.json",
    "report.json",
    "sparse",
    "chunks",
    stage_fuse::FUSED_DIR,
    stage_ortho::MAPS_DIR,
];

/// Whether `out` holds (part of) a run: an output file, or a chunk artifact. A `chunks/` with
/// nothing but the manifest and temporary files is what a run that failed before its first
/// chunk leaves: it holds no work, so the same command may start again without `--force`.
fn holds_run(out: &Path) -> bool {
    if RUN_FILES
        .iter()
        .filter(|f| **f != "chunks")
        .any(|f| out.join(f).exists())
    {
        return true;
    }
    let Ok(entries) = std::fs::read_dir(out.join("chunks")) else {
        return out.join("chunks").exists();
    };
    entries.flatten().any(|e| {
        let name = e.file_name().to_string_lossy().into_owned();
        name != MANIFEST && !name.ends_with(geoff3d_io::atomic::TEMP_SUFFIX)
    })
}

/// Check (and with `Force`, clear) the output directory; returns whether to resume.
pub fn prepare_output(
    out: &Path,
    mode: OutputMode,
    fp: &str,
    predictor: &str,
    n_chunks: usize,
) -> Result<bool, SlrfError> {
    let chunks = out.join("chunks");
    let manifest_path = chunks.join(MANIFEST);
    let has_run = holds_run(out);
    let err = |m: String| SlrfError::Output {
        path: out.to_path_buf(),
        message: m,
    };
    match mode {
        OutputMode::Force => {
            for f in RUN_FILES {
                let p = out.join(f);
                let r = if p.is_dir() {
                    std::fs::remove_dir_all(&p)
                } else if p.exists() {
                    std::fs::remove_file(&p)
                } else {
                    Ok(())
                };
                r.map_err(|e| err(format!("cannot remove {}: {e}", p.display())))?;
            }
        }
        OutputMode::Fresh if has_run => {
            let what = if out.join("report.json").exists() {
                "holds a finished run"
            } else {
                "holds a run that did not finish"
            };
            return Err(err(format!(
                "{what}; pass --resume to continue it or --force to replace it"
            )));
        }
        OutputMode::Resume if manifest_path.exists() => {
            let text = std::fs::read_to_string(&manifest_path)
                .map_err(|e| err(format!("cannot read {}: {e}", manifest_path.display())))?;
            let m: Manifest = serde_json::from_str(&text)
                .map_err(|e| err(format!("{}: {e}", manifest_path.display())))?;
            if m.fingerprint != fp {
                return Err(err(format!(
                    "holds a run with other inputs or settings (fingerprint {} here, {} now); use --force to replace it",
                    m.fingerprint, fp
                )));
            }
        }
        _ => {}
    }
    std::fs::create_dir_all(&chunks)
        .map_err(|e| err(format!("cannot create {}: {e}", chunks.display())))?;
    geoff3d_io::atomic::remove_leftovers(&chunks)?;
    let m = Manifest {
        generator: generator(),
        fingerprint: fp.into(),
        predictor: predictor.into(),
        chunks: n_chunks,
    };
    geoff3d_io::atomic::write_atomic(
        &manifest_path,
        serde_json::to_string_pretty(&m)
            .expect("manifest")
            .as_bytes(),
    )?;
    Ok(mode == OutputMode::Resume)
}

pub fn generator() -> String {
    format!("geoff3d {}", env!("CARGO_PKG_VERSION"))
}

/// Everything a run needs.
pub struct RunRequest<'a> {
    pub scene: &'a Scene,
    pub plan: &'a Plan,
    pub predictor: &'a dyn Predictor,
    pub settings: &'a RunSettings,
    pub out: &'a Path,
    pub mode: OutputMode,
    /// Seconds spent before the run (scene loading, planning incl. footprints).
    pub timings_before: Vec<(String, f64)>,
    /// Extra sections for the report (perturbation, CLI settings).
    pub report_extra: serde_json::Map<String, serde_json::Value>,
    /// `Some(B)`: the orthophoto is left to at most B part tasks (`geoff3d run ortho`, a
    /// staged run's finish); the run writes their plan instead of `orthophoto.tif`.
    pub ortho_tasks: Option<usize>,
}

/// Transforms of every chunk after alignment.
pub(crate) struct Aligned {
    pub leaf: Vec<Sim3>,
    pub pre_global: Vec<Sim3>,
    pub final_: Vec<Sim3>,
    pub edges: Vec<EdgeRecord>,
    pub global: Estimate,
}

fn align_chunks(
    req: &RunRequest,
    outcomes: &[ChunkOutcome],
    store: &ChunkStore,
) -> Result<Aligned, SlrfError> {
    let plan = req.plan;
    let s = req.settings;
    let usable: Vec<bool> = outcomes
        .iter()
        .map(|o| o.status != ChunkStatus::Failed)
        .collect();
    let leaf: Vec<Sim3> = outcomes
        .iter()
        .map(|o| {
            o.record
                .as_ref()
                .filter(|r| r.leaf.valid)
                .map_or(Sim3::identity(), |r| r.leaf.transform)
        })
        .collect();
    let chunk_views: Vec<Vec<ChunkViewRef>> = plan
        .chunks
        .iter()
        .map(|c| {
            c.all_views()
                .into_iter()
                .map(|i| ChunkViewRef {
                    scene_index: i,
                    is_core: c.core_views.contains(&i),
                })
                .collect()
        })
        .collect();
    let steps = match plan.pipeline {
        Pipeline::Hierarchical => tree_merge_steps(
            &plan
                .chunks
                .iter()
                .map(|c| c.key.clone())
                .collect::<Vec<_>>(),
        ),
        Pipeline::Temporal => chain_merge_steps(plan.chunks.len()),
    };
    let mut pre_global = leaf.clone();
    let post = PostAlignSettings {
        estimator: s.edge,
        correspondences: s.correspondences,
        seed: s.seed,
    };
    let edges = post_align(&steps, &chunk_views, &usable, store, &mut pre_global, &post)
        .map_err(SlrfError::Run)?;
    // Global: each view's camera from its core chunk, onto its prior.
    let (mut src, mut dst) = (Vec::new(), Vec::new());
    for (k, c) in plan.chunks.iter().enumerate() {
        if !usable[k] {
            continue;
        }
        let cameras = store.cameras(k).map_err(SlrfError::Run)?;
        for (pos, i) in c.all_views().into_iter().enumerate() {
            if c.core_views.contains(&i) {
                if let Some(prior) = req.scene.views[i].translation_prior {
                    src.push(pre_global[k].apply(&cameras[pos].0.t));
                    dst.push(prior);
                }
            }
        }
    }
    let global = global_align(&src, &dst, s.global, s.seed);
    let g = if global.valid {
        global.transform
    } else {
        Sim3::identity()
    };
    let final_ = pre_global.iter().map(|t| g.compose(t)).collect();
    Ok(Aligned {
        leaf,
        pre_global,
        final_,
        edges,
        global,
    })
}

/// A run up to its alignment: every chunk predicted (or read back), the transforms that put
/// them in the scene frame, and what was recorded on the way.
pub(crate) struct AlignedRun {
    pub fingerprint: String,
    pub inferred: infer::InferSummary,
    pub aligned: Aligned,
    pub store: ChunkStore,
    pub timings: Timings,
    pub notes: Vec<String>,
}

/// Inference and alignment; writes `chunks/alignment.json`.
pub(crate) fn run_until_aligned(
    req: &RunRequest,
    progress: &(dyn Fn(&Progress) + Sync),
) -> Result<AlignedRun, SlrfError> {
    let caps = req.predictor.capabilities();
    if caps.max_views < req.plan.max_views {
        return Err(SlrfError::Setting(format!(
            "the plan has up to {} views per chunk, the predictor {} takes at most {}",
            req.plan.max_views,
            req.predictor.name(),
            caps.max_views
        )));
    }
    if req.plan.chunks.iter().enumerate().any(|(k, c)| c.id != k) {
        return Err(SlrfError::Setting(
            "plan chunks are not numbered in processing order".into(),
        ));
    }
    let fp = fingerprint(req.plan, &req.predictor.name(), req.settings);
    let resume = prepare_output(
        req.out,
        req.mode,
        &fp,
        &req.predictor.name(),
        req.plan.chunks.len(),
    )?;
    let chunks_dir: PathBuf = req.out.join("chunks");
    let mut timings = Timings {
        before: req.timings_before.clone(),
        ..Default::default()
    };

    progress(&Progress::Stage("inference"));
    let t0 = Instant::now();
    let ctx = InferContext {
        scene: req.scene,
        plan: req.plan,
        predictor: req.predictor,
        settings: req.settings,
        chunks_dir: &chunks_dir,
        fingerprint: &fp,
        resume,
    };
    let inferred = run_chunks(&ctx, progress);
    timings.inference = t0.elapsed().as_secs_f64();
    timings.predictor = inferred
        .outcomes
        .iter()
        .filter(|o| o.status == ChunkStatus::Predicted)
        .filter_map(|o| Some(o.record.as_ref()?.predict_seconds))
        .sum();
    timings.chunk_io = inferred.outcomes.iter().map(|o| o.io_seconds).sum();
    let notes = inferred.notes.clone();
    if inferred
        .outcomes
        .iter()
        .all(|o| o.status == ChunkStatus::Failed)
    {
        return Err(SlrfError::Run(format!(
            "every chunk failed; first error: {}",
            inferred
                .outcomes
                .first()
                .and_then(|o| o.error.clone())
                .unwrap_or_default()
        )));
    }

    progress(&Progress::Stage("alignment"));
    let store = ChunkStore::new(chunks_dir.clone());
    let t0 = Instant::now();
    let mut notes = notes;
    let key = aligned_record::alignment_key(req, &fp, &inferred.outcomes);
    let aligned = match aligned_record::read(&chunks_dir, &key, req.plan.chunks.len()) {
        Some(recorded) => {
            notes.push(format!(
                "alignment taken from chunks/{}: computed before for the same chunks, \
                 priors and settings",
                aligned_record::ALIGNED_FILE
            ));
            recorded
        }
        None => {
            let aligned = align_chunks(req, &inferred.outcomes, &store)?;
            aligned_record::write(&chunks_dir, &key, &aligned)?;
            aligned
        }
    };
    timings.alignment = t0.elapsed().as_secs_f64();
    let adjacency: Vec<[usize; 2]> = req
        .plan
        .chunks
        .iter()
        .flat_map(|c| {
            c.neighbors
                .iter()
                .filter(move |&&n| n > c.id)
                .map(move |&n| [c.id, n])
        })
        .collect();
    write_run_alignment(
        &chunks_dir,
        &RunAlignment {
            chunks: req
                .plan
                .chunks
                .iter()
                .enumerate()
                .map(|(k, c)| ChunkAlignment {
                    id: c.id,
                    key: c.key.clone(),
                    usable: inferred.outcomes[k].status != ChunkStatus::Failed,
                    leaf: aligned.leaf[k],
                    pre_global: aligned.pre_global[k],
                    final_transform: aligned.final_[k],
                })
                .collect(),
            adjacency,
            global: if aligned.global.valid {
                aligned.global.transform
            } else {
                Sim3::identity()
            },
        },
    )?;

    Ok(AlignedRun {
        fingerprint: fp,
        inferred,
        aligned,
        store,
        timings,
        notes,
    })
}

/// Run SLRF end to end and write every output into `req.out`.
pub fn reconstruct(
    req: &RunRequest,
    progress: &(dyn Fn(&Progress) + Sync),
) -> Result<RunReport, SlrfError> {
    let t_all = Instant::now();
    let AlignedRun {
        fingerprint: fp,
        inferred,
        aligned,
        store,
        mut timings,
        mut notes,
    } = run_until_aligned(req, progress)?;

    progress(&Progress::Stage("fusion"));
    let t0 = Instant::now();
    let voxel = fusion::voxel_size(&req.settings.fusion, &inferred.outcomes, &mut notes);
    let (cloud, rows, n_fused_in, band_files) =
        match stage_fuse::fused_bands(req, &fp, &inferred.outcomes, &aligned.final_, voxel)? {
            Some(bands) => {
                notes.extend(bands.notes);
                (bands.cloud, bands.rows, bands.n_input, Some(bands.files))
            }
            None => {
                let fused = fusion::fuse_run(
                    req,
                    &inferred.outcomes,
                    &store,
                    &aligned.final_,
                    voxel,
                    &mut notes,
                )?;
                let cloud = run_cloud::RunCloud::in_memory(fused.cloud);
                (cloud, fused.rows, fused.n_input, None)
            }
        };
    // A capped cloud is no longer the bands' clouds one after the other.
    let (cloud, rows, band_files) = match fusion::cap_points(req, &cloud, &rows, &mut notes)? {
        Some((capped, rows)) => (run_cloud::RunCloud::in_memory(capped), rows, None),
        None => (cloud, rows, band_files),
    };
    timings.fusion = t0.elapsed().as_secs_f64();

    progress(&Progress::Stage("export"));
    let t0 = Instant::now();
    let heights = outputs::run_heights(req);
    let fused = outputs::FusedCloud {
        cloud: &cloud,
        rows: &rows,
        bands: band_files.as_ref(),
    };
    let outputs::Exported {
        mut written,
        cameras: cams,
        mut utm,
    } = outputs::write_outputs(
        req,
        &inferred.outcomes,
        &store,
        &aligned.final_,
        &fused,
        &heights,
        &mut notes,
    )?;
    timings.export = t0.elapsed().as_secs_f64();

    if req.settings.copc && written.laz_epsg.is_some() {
        progress(&Progress::Stage("copc"));
    }
    let t0 = Instant::now();
    written.copc = outputs::write_copc(req, &fused, &mut utm, &heights, &mut notes);
    written
        .files
        .extend(written.copc.iter().map(|c| c.file.clone()));
    timings.copc = t0.elapsed().as_secs_f64();

    if req.settings.maps.is_some() {
        progress(&Progress::Stage("maps"));
    }
    let maps = outputs::write_maps(req, &cams, &fused, utm, voxel, &heights, &mut notes);
    (written.dsm, written.ortho) = (maps.dsm, maps.ortho);
    let map_files = written.dsm.iter().map(|d| d.file.clone());
    written
        .files
        .extend(map_files.chain(written.ortho.iter().map(|o| o.file.clone())));
    (timings.dsm, timings.orthophoto) = (maps.dsm_s, maps.ortho_s);
    // The page is written from report.json, which lists it among the files.
    written
        .files
        .push(crate::report_html::REPORT_HTML.to_string());
    timings.run_total = t_all.elapsed().as_secs_f64();

    let mut report = report::build(report::ReportParts {
        req,
        fingerprint: &fp,
        inferred: &inferred,
        edges: &aligned.edges,
        global: &aligned.global,
        cloud_points: cloud.len(),
        fused_input_points: n_fused_in,
        voxel,
        written,
        timings,
        notes,
    });
    let report_path = req.out.join("report.json");
    report::write(&report_path, &report)?;
    // A page that cannot be made is a note, not a lost run (`geoff3d export report` remakes it).
    if let Err(e) = crate::report_html::write_report_html(req.out, Some(req.scene)) {
        report
            .outputs
            .files
            .retain(|f| f != crate::report_html::REPORT_HTML);
        report.notes.push(format!("report.html not written: {e}"));
        report::write(&report_path, &report)?;
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_that_failed_before_its_first_chunk_does_not_block_the_next() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path();
        // What a run leaves when every chunk failed: the manifest and a stray temporary file.
        std::fs::create_dir_all(out.join("chunks")).unwrap();
        std::fs::write(out.join("chunks").join(MANIFEST), "{}").unwrap();
        std::fs::write(out.join("chunks/chunk_00000.safetensors.1.partial"), "x").unwrap();
        assert!(!holds_run(out));
        assert!(prepare_output(out, OutputMode::Fresh, "fp", "p", 1).is_ok());
        // One finished chunk is work: refused without --resume/--force, and the message says so.
        std::fs::write(out.join("chunks/chunk_00000.safetensors"), "x").unwrap();
        assert!(holds_run(out));
        let err = prepare_output(out, OutputMode::Fresh, "fp", "p", 1)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("did not finish") && err.contains("--resume") && err.contains("--force"),
            "{err}"
        );
    }
}
