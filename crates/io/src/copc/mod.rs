//! Cloud Optimized Point Cloud (COPC 1.0) writer: a LAZ 1.4 file whose points are stored as an
//! octree, one LAZ chunk per node, with the hierarchy (where each node's chunk is) in an
//! extended VLR, so a web viewer can fetch the coarse levels first and the fine ones where the
//! user looks, by HTTP range requests.
//!
//! Layout (COPC 1.0): the LAS 1.4 header; the COPC info VLR first (it must start at byte 429);
//! the LASzip VLR (layered chunked compression, variable-size chunks); the CRS as an OGC WKT
//! VLR; the point data (the LAZ chunk-table offset, one chunk per node in breadth-first order,
//! the chunk table); the hierarchy EVLR, one page holding every node. Point format 7 (RGB)
//! or 6 without colours, 1 mm scale, every point return 1 of 1.
//!
//! Existing Rust COPC writers were not used: `copc-rs` 0.5 (the one published) documents that
//! its levels are not even subsamples ("the written files will look bad in viewers"), draws
//! them with an unseeded random generator, and pins an older `las`.

mod buckets;
mod bytes;
mod check;
mod columns;
mod hierarchy;
mod octree;
mod parts;
mod read;

pub use buckets::{write_bucketed, BucketFile, BucketPoint};
pub use check::{check_cloud, check_wkt, CHECK_CLOUDS};
pub use columns::{gather_columns, plan_columns, GatheredPart};
pub use octree::{Cube, Node, NodeKey, CELLS, MAX_LEVEL};
pub use parts::{
    assemble_copc, read_part, write_part, CopcFrame, PartFile, PartIndex, PartPoints, StoredPoint,
};
pub use read::{read_copc, CopcFile, CopcNode};

use crate::error::Result;
use crate::las::refuse_unstorable;
use rayon::prelude::*;
use std::path::Path;

/// What was written.
#[derive(Clone, Debug, PartialEq)]
pub struct CopcSummary {
    pub points: u64,
    pub nodes: usize,
    /// The deepest level holding points (0 = the root only).
    pub deepest_level: u32,
    /// Point spacing at the root (m); each level halves it.
    pub root_spacing: f64,
    pub cube: Cube,
    pub bytes: u64,
}

/// Writes `points` (projected coordinates, metres) with optional 8-bit colours as a COPC file
/// at `path`, the CRS given as OGC WKT. Atomic; the bytes depend only on the input, not on
/// the thread count.
pub fn write_copc(
    path: &Path,
    points: &[[f64; 3]],
    colors: Option<&[[u8; 3]]>,
    wkt: &str,
) -> Result<CopcSummary> {
    let extent = refuse_unstorable(path, points, colors)?;
    let frame = CopcFrame::new(path, extent, points.len() as u64, colors.is_some())?;
    let quantised: Vec<[i32; 3]> = points.par_iter().map(|p| frame.quantise(p)).collect();
    let layout = frame.layout(path, wkt)?;
    let mut summary = None;
    crate::atomic::write_atomic_seekable(path, |w| {
        layout.write_prefix(w, None)?;
        // The whole cloud is one part split at the root: its chunks are every node's.
        let part = parts::code_part(
            &frame,
            layout.coder(),
            0,
            PartPoints {
                xyz: &quantised,
                rgb: colors,
                index: None,
            },
            w,
        )?;
        let entries = parts::entries_from(&part.chunks, layout.first_chunk_offset());
        let bytes = parts::write_tail(w, &layout, &entries)?;
        summary = Some(CopcSummary {
            points: points.len() as u64,
            nodes: entries.len(),
            deepest_level: entries.last().map_or(0, |e| e.key.level),
            root_spacing: frame.cube.root_spacing(),
            cube: frame.cube,
            bytes,
        });
        Ok(())
    })?;
    Ok(summary.expect("written"))
}
