//! Seam edges from a run's `chunks/` directory: for every pair of adjacent chunks, each side's
//! own confidence-masked points of the views both predicted, placed by the chunk's transform
//! after post-alignment and before the final global alignment (SPEC-EVAL `seam_3d`, `seam_z`).

use crate::error::{EvalError, Result};
use crate::sample::{sample_indices, stream};
use crate::seam::{SeamEdge, SEAM_MAX_POINTS};
use geoff3d_core::depth_map::{confidence_mask, unproject_depth, CONFIDENCE_DROP};
use geoff3d_io::chunk_artifact::{artifact_path, ChunkArtifact};
use geoff3d_io::run_alignment::{read_run_alignment, ALIGNMENT_FILE};
use std::collections::HashMap;
use std::path::Path;

/// Seam edges of the run in `outdir`, or `None` when it has no `chunks/alignment.json`.
/// Each view contributes at most ⌈20,000 / #shared⌉ points per side, drawn by seeded streams,
/// so memory stays bounded by the edge, not the chunk.
pub fn seam_edges_from_run(outdir: &Path, seed: u64) -> Result<Option<Vec<SeamEdge>>> {
    let chunks_dir = outdir.join("chunks");
    if !chunks_dir.join(ALIGNMENT_FILE).is_file() {
        return Ok(None);
    }
    let alignment = read_run_alignment(&chunks_dir)?;
    let by_id: HashMap<usize, usize> = alignment
        .chunks
        .iter()
        .enumerate()
        .map(|(k, c)| (c.id, k))
        .collect();
    let mut cache: Option<(usize, ChunkArtifact)> = None;
    let mut edges = Vec::new();
    for (e, &[a, b]) in alignment.adjacency.iter().enumerate() {
        let (Some(&ka), Some(&kb)) = (by_id.get(&a), by_id.get(&b)) else {
            return Err(EvalError::Input(format!(
                "{}: adjacency names chunk {a} or {b}, which is not listed",
                chunks_dir.join(ALIGNMENT_FILE).display()
            )));
        };
        if !alignment.chunks[ka].usable || !alignment.chunks[kb].usable {
            continue;
        }
        // Keep the artifact shared with the previous edge (edges are listed by first chunk).
        let art_a = match cache.take() {
            Some((id, art)) if id == a => art,
            _ => ChunkArtifact::read(&artifact_path(&chunks_dir, a))?,
        };
        let art_b = ChunkArtifact::read(&artifact_path(&chunks_dir, b))?;
        let shared: Vec<usize> = art_a
            .meta
            .views
            .iter()
            .map(|v| v.scene_index)
            .filter(|i| art_b.meta.views.iter().any(|w| w.scene_index == *i))
            .collect();
        if !shared.is_empty() {
            let per_view = SEAM_MAX_POINTS.div_ceil(shared.len());
            let side = |art: &ChunkArtifact, k: usize, which: u64| -> Vec<Vec<[f64; 3]>> {
                let t = alignment.chunks[k].pre_global;
                shared
                    .iter()
                    .enumerate()
                    .map(|(j, idx)| {
                        let pos = art
                            .meta
                            .views
                            .iter()
                            .position(|v| v.scene_index == *idx)
                            .expect("shared view");
                        let v = &art.views[pos];
                        let keep = confidence_mask(&v.depth, &v.confidence, CONFIDENCE_DROP);
                        let pts =
                            unproject_depth(&v.c2w, &v.pixel_rays(), &v.depth, Some(&keep), 1);
                        let s = stream::SEAM_BASE
                            + 7919 * (e as u64 + 1)
                            + 2 * (j as u64) * 1_000_003
                            + which;
                        sample_indices(pts.len(), per_view, seed, s)
                            .into_iter()
                            .map(|i| {
                                let p = t.apply(&pts[i].1);
                                [p.x, p.y, p.z]
                            })
                            .collect()
                    })
                    .collect()
            };
            edges.push(SeamEdge {
                chunk_a: a,
                chunk_b: b,
                side_a: side(&art_a, ka, 0),
                side_b: side(&art_b, kb, 1),
            });
        }
        cache = Some((a, art_a));
    }
    Ok(Some(edges))
}
