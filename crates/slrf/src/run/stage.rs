//! A run in stages over one run directory, for executors beyond one process (`geoff3d run
//! prepare|chunk|finish`, the Ray executor): `prepare` records the plan and the task graph
//! (`dag.json`: every chunk's level and the chunks it depends on), `chunk` predicts chunks whose
//! dependencies are done, `finish` is the run resumed with every chunk on disk. Staged runs use
//! level-synchronous propagation, so a chunk's inputs are fixed by the graph, whatever runs
//! when; every write is atomic and a chunk already done is kept, so a task can be retried.

use super::infer::{intrinsics_policy, predict_staged_chunk, InferContext, IntrinsicsPolicy};
use super::levels::{propagation_levels, PropagationOrder};
use super::{fingerprint, prepare_output, RunRequest};
use crate::error::SlrfError;
use geoff3d_io::chunk_artifact::{artifact_path, ChunkArtifact};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

pub const DAG_FILE: &str = "dag.json";

/// One task of the graph.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DagChunk {
    pub id: usize,
    pub key: String,
    pub level: usize,
    pub views: usize,
    /// Chunks whose artifacts this one reads (earlier levels only).
    pub depends_on: Vec<usize>,
}

/// `dag.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Dag {
    pub generator: String,
    pub fingerprint: String,
    pub levels: usize,
    pub chunks: Vec<DagChunk>,
}

/// The task graph of a request: a chunk depends on the chunks of earlier levels that share a
/// view with it (its depth priors), and on all of them while intrinsics are recovered from the
/// first chunk (the camera comes from whichever of them finished first in chunk order).
pub fn dag(req: &RunRequest) -> Dag {
    let plan = req.plan;
    let levels = propagation_levels(&plan.chunks);
    let caps = req.predictor.capabilities();
    let bootstrap = intrinsics_policy(req.scene, plan, &caps) == IntrinsicsPolicy::Bootstrap;
    let propagate = req.settings.propagation && caps.depth_prior;
    let views: Vec<Vec<usize>> = plan.chunks.iter().map(|c| c.all_views()).collect();
    // The chunks holding each view, ascending: a chunk's dependencies come from its views'
    // lists rather than from every earlier chunk (16k chunks at 200k views).
    let mut holders: HashMap<usize, Vec<usize>> = HashMap::new();
    for (k, vs) in views.iter().enumerate() {
        for &v in vs {
            holders.entry(v).or_default().push(k);
        }
    }
    let chunks = plan
        .chunks
        .iter()
        .enumerate()
        .map(|(k, c)| {
            let depends_on: Vec<usize> = if bootstrap {
                (0..k).filter(|&j| levels[j] < levels[k]).collect()
            } else if propagate {
                let shared: BTreeSet<usize> = views[k]
                    .iter()
                    .flat_map(|v| holders[v].iter().copied())
                    .filter(|&j| j < k && levels[j] < levels[k])
                    .collect();
                shared.into_iter().collect()
            } else {
                Vec::new()
            };
            DagChunk {
                id: c.id,
                key: c.key.clone(),
                level: levels[k],
                views: views[k].len(),
                depends_on,
            }
        })
        .collect();
    Dag {
        generator: super::generator(),
        fingerprint: fingerprint(plan, &req.predictor.name(), req.settings),
        levels: levels.last().map_or(0, |l| l + 1),
        chunks,
    }
}

pub(crate) fn check_level(req: &RunRequest) -> Result<(), SlrfError> {
    if req.settings.propagation_order != PropagationOrder::Level {
        return Err(SlrfError::Setting(
            "a staged run needs --propagation-order level (chunks run in any order within a level)"
                .into(),
        ));
    }
    Ok(())
}

/// Sets up `req.out` for a staged run (as a fresh, forced or resumed `reconstruct` would) and
/// writes `dag.json`.
pub fn prepare(req: &RunRequest) -> Result<Dag, SlrfError> {
    check_level(req)?;
    let d = dag(req);
    prepare_output(
        req.out,
        req.mode,
        &d.fingerprint,
        &req.predictor.name(),
        req.plan.chunks.len(),
    )?;
    let text = serde_json::to_string_pretty(&d).expect("dag serialises") + "\n";
    geoff3d_io::atomic::write_atomic(&req.out.join(DAG_FILE), text.as_bytes())?;
    Ok(d)
}

/// What `chunk` did.
#[derive(Clone, Debug, PartialEq)]
pub enum ChunkTask {
    Predicted {
        seconds: f64,
    },
    /// Its artifact was already there for this run.
    Kept,
}

fn chunks_dir(out: &Path) -> PathBuf {
    out.join("chunks")
}

/// Whether chunk `k`'s artifact for this run is on disk (its header says so; writes are
/// atomic, so a file there is whole).
fn done(out: &Path, k: usize, fp: &str) -> bool {
    ChunkArtifact::read_meta(&artifact_path(&chunks_dir(out), k))
        .is_ok_and(|m| m.run_fingerprint == fp && m.chunk_id == k)
}

/// Predicts chunk `k` of a prepared run and writes its artifact; one already done is kept.
pub fn chunk(req: &RunRequest, k: usize) -> Result<ChunkTask, SlrfError> {
    check_level(req)?;
    let d: Dag = std::fs::read_to_string(req.out.join(DAG_FILE))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .ok_or_else(|| {
            SlrfError::Run(format!(
                "{}: no readable {DAG_FILE}; run `geoff3d run prepare` first",
                req.out.display()
            ))
        })?;
    let fp = fingerprint(req.plan, &req.predictor.name(), req.settings);
    if d.fingerprint != fp {
        return Err(SlrfError::Run(format!(
            "{}: prepared for other inputs or settings (fingerprint {} there, {fp} now)",
            req.out.display(),
            d.fingerprint
        )));
    }
    let Some(task) = d.chunks.get(k) else {
        return Err(SlrfError::Setting(format!(
            "chunk {k}: the plan has chunks 0 to {}",
            d.chunks.len().saturating_sub(1)
        )));
    };
    if done(req.out, k, &d.fingerprint) {
        return Ok(ChunkTask::Kept);
    }
    let dir = chunks_dir(req.out);
    let ctx = InferContext {
        scene: req.scene,
        plan: req.plan,
        predictor: req.predictor,
        settings: req.settings,
        chunks_dir: &dir,
        fingerprint: &d.fingerprint,
        resume: true,
    };
    let (artifact, seconds) = predict_staged_chunk(&ctx, k, &task.depends_on)
        .map_err(|e| SlrfError::Run(format!("chunk {k}: {e}")))?;
    artifact.write(&artifact_path(&dir, k))?;
    Ok(ChunkTask::Predicted { seconds })
}

/// The chunks of a prepared run not yet on disk.
pub fn missing_chunks(req: &RunRequest) -> Vec<usize> {
    let fp = fingerprint(req.plan, &req.predictor.name(), req.settings);
    (0..req.plan.chunks.len())
        .filter(|&k| !done(req.out, k, &fp))
        .collect()
}
