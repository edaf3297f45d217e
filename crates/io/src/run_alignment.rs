//! `chunks/alignment.json`: the similarity each chunk of a reconstruction was given (leaf
//! anchoring, after the post-alignment, final) and the chunk adjacency. With the chunk
//! artifacts it lets the evaluation compute seam errors "after post-alignment, before the final
//! global alignment" without re-running anything.

use crate::atomic::write_atomic;
use crate::error::{IoError, Result};
use geoff3d_core::Sim3;
use serde::{Deserialize, Serialize};
use std::path::Path;

pub const ALIGNMENT_FILE: &str = "alignment.json";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChunkAlignment {
    pub id: usize,
    pub key: String,
    /// False for a chunk whose prediction failed (no artifact).
    pub usable: bool,
    pub leaf: Sim3,
    /// Leaf anchoring followed by the hierarchical post-alignment.
    pub pre_global: Sim3,
    /// `global ∘ pre_global`: what the outputs use.
    pub final_transform: Sim3,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunAlignment {
    pub chunks: Vec<ChunkAlignment>,
    /// Undirected chunk adjacency (ids, a < b).
    pub adjacency: Vec<[usize; 2]>,
    pub global: Sim3,
}

pub fn write_run_alignment(chunks_dir: &Path, a: &RunAlignment) -> Result<()> {
    let path = chunks_dir.join(ALIGNMENT_FILE);
    let text =
        serde_json::to_string_pretty(a).map_err(|e| IoError::format(&path, e.to_string()))?;
    write_atomic(&path, (text + "\n").as_bytes())
}

pub fn read_run_alignment(chunks_dir: &Path) -> Result<RunAlignment> {
    let path = chunks_dir.join(ALIGNMENT_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| IoError::io(&path, e))?;
    serde_json::from_str(&text).map_err(|e| IoError::format(&path, e.to_string()))
}
