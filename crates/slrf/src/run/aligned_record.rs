//! The alignment of a run kept beside its chunks (`chunks/aligned.json`): the transforms,
//! edges and global estimate that the alignment computed, with a key of everything they came
//! from (the run's fingerprint, the alignment settings, the translation priors and every
//! chunk's outcome). A staged run's finish takes what `run align` computed, and a resumed run
//! what the run before it computed, instead of aligning again, when the key is the same. The
//! numbers come back exactly (serde_json round-trips f64), so the outputs are the bytes a fresh
//! alignment gives.

use super::infer::{ChunkOutcome, ChunkStatus};
use super::{Aligned, RunRequest};
use crate::align::estimate::Estimate;
use crate::align::EdgeRecord;
use crate::error::SlrfError;
use geoff3d_core::Sim3;
use geoff3d_io::atomic::write_atomic;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub const ALIGNED_FILE: &str = "aligned.json";

#[derive(Serialize, Deserialize)]
struct Recorded {
    key: String,
    leaf: Vec<Sim3>,
    pre_global: Vec<Sim3>,
    final_transforms: Vec<Sim3>,
    edges: Vec<EdgeRecord>,
    global: Estimate,
}

fn path(chunks_dir: &Path) -> PathBuf {
    chunks_dir.join(ALIGNED_FILE)
}

/// FNV-1a 64 of the JSON of what the alignment reads besides the chunk artifacts' maps (which
/// the chunks' records and the fingerprint stand for).
pub(crate) fn alignment_key(
    req: &RunRequest,
    fingerprint: &str,
    outcomes: &[ChunkOutcome],
) -> String {
    let s = req.settings;
    let priors: Vec<_> = req
        .scene
        .views
        .iter()
        .map(|v| v.translation_prior)
        .collect();
    let chunks: Vec<_> = outcomes
        .iter()
        .map(|o| (o.status != ChunkStatus::Failed, &o.record))
        .collect();
    let key = serde_json::json!({
        "fingerprint": fingerprint,
        "edge": s.edge,
        "global": s.global,
        "correspondences": s.correspondences,
        "seed": s.seed,
        "priors": priors,
        "chunks": chunks,
    });
    let h = geoff3d_core::hash::fnv1a64(key.to_string().bytes());
    format!("{h:016x}")
}

/// The alignment recorded for `key` with `chunks` chunks, if there is one.
pub(crate) fn read(chunks_dir: &Path, key: &str, chunks: usize) -> Option<Aligned> {
    let text = std::fs::read_to_string(path(chunks_dir)).ok()?;
    let r: Recorded = serde_json::from_str(&text).ok()?;
    let sizes = [r.leaf.len(), r.pre_global.len(), r.final_transforms.len()];
    (r.key == key && sizes == [chunks; 3]).then_some(Aligned {
        leaf: r.leaf,
        pre_global: r.pre_global,
        final_: r.final_transforms,
        edges: r.edges,
        global: r.global,
    })
}

/// Records `aligned` for `key`.
pub(crate) fn write(chunks_dir: &Path, key: &str, aligned: &Aligned) -> Result<(), SlrfError> {
    let r = Recorded {
        key: key.to_string(),
        leaf: aligned.leaf.clone(),
        pre_global: aligned.pre_global.clone(),
        final_transforms: aligned.final_.clone(),
        edges: aligned.edges.clone(),
        global: aligned.global,
    };
    let text = serde_json::to_string(&r).expect("serialises") + "\n";
    Ok(write_atomic(&path(chunks_dir), text.as_bytes())?)
}
