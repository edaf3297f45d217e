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

mod check;
mod hierarchy;
mod octree;
mod read;

pub use check::{check_cloud, check_wkt, CHECK_CLOUDS};
pub use octree::{Cube, NodeKey, CELLS, MAX_LEVEL};
pub use read::{read_copc, CopcFile, CopcNode};

use crate::error::{IoError, Result};
use crate::las::{las_offsets, refuse_unstorable, LAS_SCALE};
use crate::las14::{CopcInfo, Layout, Patch, PointRecord};
use hierarchy::Entry;
use rayon::prelude::*;
use std::io::{Seek, SeekFrom, Write};
use std::path::Path;

/// Points compressed per batch: the batch's raw records and compressed chunks are what is held
/// in memory at once (~36 MB raw per million points), whatever the size of the cloud.
const POINTS_PER_BATCH: usize = 1 << 20;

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
    if points.is_empty() {
        return Err(IoError::format(path, "COPC: no points to write"));
    }
    if points.len() > u32::MAX as usize {
        return Err(IoError::format(
            path,
            format!("COPC: {} points, more than 2^32", points.len()),
        ));
    }
    let offsets = las_offsets(path, &extent)?;
    // The octree is built on the stored (1 mm) coordinates, so the nodes hold the points a
    // reader decodes, not the unrounded ones.
    let quantised: Vec<[i32; 3]> = points
        .par_iter()
        .map(|p| std::array::from_fn(|k| ((p[k] - offsets[k]) / LAS_SCALE).round() as i32))
        .collect();
    let stored = |i: usize| -> [f64; 3] {
        std::array::from_fn(|k| offsets[k] + f64::from(quantised[i][k]) * LAS_SCALE)
    };
    // Minima and maxima are exact in any order, so the parallel fold is the serial one.
    let empty = || ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    let (min, max) = (0..points.len())
        .into_par_iter()
        .fold(empty, |(mut lo, mut hi), i| {
            let p = stored(i);
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
            (lo, hi)
        })
        .reduce(empty, |(lo, hi), (l2, h2)| {
            (
                std::array::from_fn(|k| lo[k].min(l2[k])),
                std::array::from_fn(|k| hi[k].max(h2[k])),
            )
        });
    let cube = Cube::around(min, max);
    let deepest = octree::deepest_level(&cube, LAS_SCALE);
    let nodes = octree::build(points.len(), stored, &cube, deepest);
    let layout = Layout::new(
        points.len() as u64,
        colors.is_some(),
        offsets,
        [min, max],
        Some(CopcInfo {
            center: cube.center,
            halfsize: cube.halfsize,
            root_spacing: cube.root_spacing(),
        }),
        wkt,
    )
    .map_err(|m| IoError::format(path, format!("COPC: {m}")))?;
    let mut entries = Vec::with_capacity(nodes.len());
    let mut bytes = 0;
    crate::atomic::write_atomic_seekable(path, |w| {
        layout.write_prefix(w, None)?;
        let mut chunk_table = laz::laszip::ChunkTable::with_capacity(nodes.len());
        let mut at = layout.first_chunk_offset();
        for batch in batches(&nodes) {
            let chunks: Vec<std::io::Result<Vec<u8>>> = batch
                .par_iter()
                .map(|node| {
                    let records = node.points.iter().map(|&i| PointRecord {
                        xyz: quantised[i as usize],
                        rgb: colors.map(|c| c[i as usize]),
                    });
                    layout.coder().compress_chunk(records)
                })
                .collect();
            for (node, chunk) in batch.iter().zip(chunks) {
                let chunk = chunk?;
                w.write_all(&chunk)?;
                chunk_table.push(laz::laszip::ChunkTableEntry {
                    point_count: node.points.len() as u64,
                    byte_count: chunk.len() as u64,
                });
                entries.push(Entry {
                    key: node.key,
                    offset: at,
                    bytes: chunk.len() as u64,
                    points: node.points.len() as u64,
                });
                at += chunk.len() as u64;
            }
        }
        let chunk_table_offset = at;
        chunk_table.write_to(&mut *w, layout.laz_vlr())?;
        let evlr_offset = w.stream_position()?;
        let hierarchy = hierarchy::hierarchy_evlr(&entries)?;
        w.write_all(&hierarchy)?;
        bytes = w.stream_position()?;
        w.seek(SeekFrom::Start(0))?;
        layout.write_prefix(
            w,
            Some(Patch {
                chunk_table_offset,
                evlr_offset,
                hierarchy_entries: entries.len() as u64,
            }),
        )?;
        w.seek(SeekFrom::Start(bytes))?;
        Ok(())
    })?;
    Ok(CopcSummary {
        points: points.len() as u64,
        nodes: nodes.len(),
        deepest_level: nodes.last().map_or(0, |n| n.key.level),
        root_spacing: cube.root_spacing(),
        cube,
        bytes,
    })
}

/// Consecutive runs of nodes of about [`POINTS_PER_BATCH`] points (at least one node each).
fn batches(nodes: &[octree::Node]) -> Vec<&[octree::Node]> {
    let mut out = Vec::new();
    let mut start = 0;
    let mut count = 0;
    for (i, node) in nodes.iter().enumerate() {
        count += node.points.len();
        if count >= POINTS_PER_BATCH {
            out.push(&nodes[start..=i]);
            start = i + 1;
            count = 0;
        }
    }
    if start < nodes.len() {
        out.push(&nodes[start..]);
    }
    out
}
