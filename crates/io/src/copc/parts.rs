//! A COPC file written in parts, by separate tasks, and put together: the bytes
//! [`super::write_copc`] writes for the whole cloud at once.
//!
//! A point's node depends only on the points of its root cell (the cell of the root's grid
//! around it; [`octree`]), and for a split level of at most 7 each root cell lies within one
//! node of that level. So a part that holds every point of some nodes of the split level (the
//! columns of nodes above some squares of the ground, [`CopcFrame::column`]) places its points
//! exactly as the whole cloud does, and codes the nodes of its subtrees (the split level and
//! deeper) as the file's chunks. What it cannot finish are the nodes above the split: those
//! hold points of other parts too, so it hands over its points of them, and the subtree roots
//! too small to keep, and the finish merges those, folds the small leaves above the split
//! and codes these few nodes (levels 0 to split − 1), then copies every chunk into place.
//!
//! The frame (offsets, bounds, the octree's cube) depends on the cloud's extent and count
//! alone, which the parts know before any point is placed.

use super::bytes::ByteReader;
use super::hierarchy::{hierarchy_evlr, Entry};
use super::octree::{self, code_of, fold_top, node_of, Cube, Node, NodeKey, Placed, CELL_BITS};
use crate::error::{IoError, Result};
use crate::las::{las_offsets, LAS_SCALE};
use crate::las14::{CopcInfo, Layout, Patch, PointCoder, PointRecord};
use rayon::prelude::*;
use std::collections::HashMap;
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// Points compressed per batch: the batch's raw records and compressed chunks are what is held
/// in memory at once (~36 MB raw per million points), whatever the size of the cloud.
const POINTS_PER_BATCH: usize = 1 << 20;

const PART_MAGIC: &[u8; 8] = b"G3DCOPCP";
const PART_END: &[u8; 8] = b"G3DCOPCE";
/// Magic, key, split level.
const PART_HEADER_LEN: u64 = 8 + 8 + 4;
/// The index offset and the end magic.
const PART_TRAILER_LEN: u64 = 16;
/// Bytes of a node key, a chunk entry, a top point, a spilled point in a part file.
const KEY_LEN: usize = 16;
const CHUNK_LEN: usize = KEY_LEN + 16;
const TOP_POINT_LEN: usize = 8 + 4 + 12 + 3;
const STORED_POINT_LEN: usize = 12 + 3;

/// What every part of one file agrees on, from the cloud's extent and count.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CopcFrame {
    pub points: u64,
    pub has_color: bool,
    pub offsets: [f64; 3],
    /// The stored points' smallest and largest coordinates (the header's bounds).
    pub bounds: [[f64; 3]; 2],
    pub cube: Cube,
    pub deepest: u32,
}

impl CopcFrame {
    /// The frame of `points` points of `extent` (the smallest and largest coordinate on each
    /// axis, of finite points); `path` names the file in errors.
    pub fn new(
        path: &Path,
        extent: [[f64; 3]; 2],
        points: u64,
        has_color: bool,
    ) -> Result<CopcFrame> {
        if points == 0 {
            return Err(IoError::format(path, "COPC: no points to write"));
        }
        if points > u64::from(u32::MAX) {
            return Err(IoError::format(
                path,
                format!("COPC: {points} points, more than 2^32"),
            ));
        }
        let offsets = las_offsets(path, &extent)?;
        // Storing rounds monotonically, so the stored extent is the extent's ends stored.
        let bounds = extent.map(|p| stored(&offsets, quantise(&offsets, &p)));
        let cube = Cube::around(bounds[0], bounds[1]);
        Ok(CopcFrame {
            points,
            has_color,
            offsets,
            bounds,
            cube,
            deepest: octree::deepest_level(&cube, LAS_SCALE),
        })
    }

    /// A point's stored coordinates (units of [`LAS_SCALE`] about the offsets).
    pub fn quantise(&self, p: &[f64; 3]) -> [i32; 3] {
        quantise(&self.offsets, p)
    }

    /// The coordinates a reader decodes from `q`; the octree is built on these, so the
    /// nodes hold the points a reader sees, not the unrounded ones.
    pub fn stored(&self, q: [i32; 3]) -> [f64; 3] {
        stored(&self.offsets, q)
    }

    /// The file's header and VLRs.
    pub fn layout(&self, path: &Path, wkt: &str) -> Result<Layout> {
        Layout::new(
            self.points,
            self.has_color,
            self.offsets,
            self.bounds,
            Some(CopcInfo {
                center: self.cube.center,
                halfsize: self.cube.halfsize,
                root_spacing: self.cube.root_spacing(),
            }),
            wkt,
        )
        .map_err(|m| IoError::format(path, format!("COPC: {m}")))
    }

    /// The split level for about `parts` parts: the first with at least four columns per
    /// part, at most 7 (so each root cell lies in one node of it) and not below the deepest
    /// level; 0 (one part holds everything) for one part.
    pub fn split_level(&self, parts: usize) -> u32 {
        if parts <= 1 {
            return 0;
        }
        let cap = CELL_BITS.min(self.deepest);
        (1..=cap)
            .find(|&k| (1u64 << (2 * k)) >= 4 * parts as u64)
            .unwrap_or(cap)
    }

    /// The column (x, y of its nodes at level `split`) of stored point `q`.
    pub fn column(&self, q: [i32; 3], split: u32) -> [u32; 2] {
        let key = node_of(code_of(&self.cube, &self.stored(q)), split);
        [key.x, key.y]
    }

    /// The ground box (x, y ranges) a column's points can lie in, unstored: widened by a
    /// centimetre against rounding, and open beyond the cube's sides (points on its far faces
    /// belong to the last column).
    pub fn column_box(&self, split: u32, column: [u32; 2]) -> [[f64; 2]; 2] {
        let n = 1u32 << split;
        let size = 2.0 * self.cube.halfsize / f64::from(n);
        std::array::from_fn(|k| {
            let base = self.cube.center[k] - self.cube.halfsize + f64::from(column[k]) * size;
            let lo = if column[k] == 0 {
                f64::NEG_INFINITY
            } else {
                base - 0.01
            };
            let hi = if column[k] + 1 == n {
                f64::INFINITY
            } else {
                base + size + 0.01
            };
            [lo, hi]
        })
    }
}

fn quantise(offsets: &[f64; 3], p: &[f64; 3]) -> [i32; 3] {
    // In range: `las_offsets` refused extents an i32 cannot hold.
    std::array::from_fn(|k| crate::las::scaled(p[k], offsets[k]) as i32)
}

fn stored(offsets: &[f64; 3], q: [i32; 3]) -> [f64; 3] {
    std::array::from_fn(|k| offsets[k] + f64::from(q[k]) * LAS_SCALE)
}

/// A point as stored: its quantised coordinates and colour (zero without colours).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StoredPoint {
    pub xyz: [i32; 3],
    pub rgb: [u8; 3],
}

/// A point of a node above the split, with what orders it among other parts' points.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TopPoint {
    pub code: u64,
    pub index: u32,
    pub point: StoredPoint,
}

/// The points a part holds: every point of its columns.
pub struct PartPoints<'a> {
    /// Stored coordinates ([`CopcFrame::quantise`]).
    pub xyz: &'a [[i32; 3]],
    pub rgb: Option<&'a [[u8; 3]]>,
    /// Each point's index in the whole cloud (its position there when `None`).
    pub index: Option<&'a [u32]>,
}

/// A chunk a part wrote, in the order written.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChunkInfo {
    pub key: NodeKey,
    pub points: u64,
    pub bytes: u64,
}

/// What a part made: its chunks (the split level and deeper), its points of the nodes
/// above, and its subtree roots too small to keep.
#[derive(Clone, Debug, PartialEq)]
pub struct PartIndex {
    pub split: u32,
    pub chunks: Vec<ChunkInfo>,
    pub top: Vec<Node<TopPoint>>,
    pub spilled: Vec<Node<StoredPoint>>,
}

/// Places the points of a part and writes its chunks to `sink`, in file order.
pub fn code_part(
    frame: &CopcFrame,
    coder: &PointCoder,
    split: u32,
    points: PartPoints,
    sink: &mut impl Write,
) -> std::io::Result<PartIndex> {
    let stored = |l: usize| StoredPoint {
        xyz: points.xyz[l],
        rgb: points.rgb.map_or([0; 3], |c| c[l]),
    };
    let placed: Vec<Placed> = (0..points.xyz.len())
        .into_par_iter()
        .map(|l| Placed {
            code: code_of(&frame.cube, &frame.stored(points.xyz[l])),
            index: points.index.map_or(l as u32, |ix| ix[l]),
            local: l as u32,
        })
        .collect();
    let trees = octree::subtrees(placed, frame.deepest, split);
    let mut chunks = Vec::with_capacity(trees.nodes.len());
    for batch in batches(&trees.nodes) {
        let coded: Vec<std::io::Result<Vec<u8>>> = batch
            .par_iter()
            .map(|node| {
                let records = node.points.iter().map(|&l| PointRecord {
                    xyz: points.xyz[l as usize],
                    rgb: points.rgb.map(|c| c[l as usize]),
                });
                coder.compress_chunk(records)
            })
            .collect();
        for (node, chunk) in batch.iter().zip(coded) {
            let chunk = chunk?;
            sink.write_all(&chunk)?;
            chunks.push(ChunkInfo {
                key: node.key,
                points: node.points.len() as u64,
                bytes: chunk.len() as u64,
            });
        }
    }
    Ok(PartIndex {
        split,
        chunks,
        top: trees
            .top
            .into_iter()
            .map(|n| Node {
                key: n.key,
                points: n
                    .points
                    .iter()
                    .map(|p| TopPoint {
                        code: p.code,
                        index: p.index,
                        point: stored(p.local as usize),
                    })
                    .collect(),
            })
            .collect(),
        spilled: trees
            .spilled
            .into_iter()
            .map(|n| Node {
                key: n.key,
                points: n.points.iter().map(|&l| stored(l as usize)).collect(),
            })
            .collect(),
    })
}

/// Consecutive runs of nodes of about [`POINTS_PER_BATCH`] points (at least one node each).
pub(crate) fn batches<P>(nodes: &[Node<P>]) -> Vec<&[Node<P>]> {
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

/// Where each node's chunk is, from chunks written one after the other from `first`.
pub(crate) fn entries_from(chunks: &[ChunkInfo], first: u64) -> Vec<Entry> {
    let mut at = first;
    chunks
        .iter()
        .map(|c| {
            let e = Entry {
                key: c.key,
                offset: at,
                bytes: c.bytes,
                points: c.points,
            };
            at += c.bytes;
            e
        })
        .collect()
}

/// After the last chunk: the chunk table, the hierarchy EVLR, then the header again with
/// where they are. Returns the file's length.
pub(crate) fn write_tail<W: Write + Seek>(
    w: &mut W,
    layout: &Layout,
    entries: &[Entry],
) -> std::io::Result<u64> {
    let mut chunk_table = laz::laszip::ChunkTable::with_capacity(entries.len());
    for e in entries {
        chunk_table.push(laz::laszip::ChunkTableEntry {
            point_count: e.points,
            byte_count: e.bytes,
        });
    }
    let chunk_table_offset = entries
        .last()
        .map_or(layout.first_chunk_offset(), |e| e.offset + e.bytes);
    chunk_table.write_to(&mut *w, layout.laz_vlr())?;
    let evlr_offset = w.stream_position()?;
    w.write_all(&hierarchy_evlr(entries)?)?;
    let bytes = w.stream_position()?;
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
    Ok(bytes)
}

fn put_key(out: &mut Vec<u8>, key: NodeKey) {
    for v in [key.level, key.x, key.y, key.z] {
        out.extend(v.to_le_bytes());
    }
}

fn put_point(out: &mut Vec<u8>, p: &StoredPoint) {
    for v in p.xyz {
        out.extend(v.to_le_bytes());
    }
    out.extend(p.rgb);
}

/// Codes a part and writes it to `path` (atomic): a header with `key` (what the part was
/// made for, checked when it is read), its chunks, then its index.
pub fn write_part(
    path: &Path,
    key: u64,
    frame: &CopcFrame,
    split: u32,
    points: PartPoints,
) -> Result<PartIndex> {
    let coder = PointCoder::new(frame.has_color)
        .map_err(|m| IoError::format(path, format!("COPC: {m}")))?;
    let mut index = None;
    crate::atomic::write_atomic_seekable(path, |w| {
        w.write_all(PART_MAGIC)?;
        w.write_all(&key.to_le_bytes())?;
        w.write_all(&split.to_le_bytes())?;
        let part = code_part(frame, &coder, split, points, w)?;
        let index_offset = w.stream_position()?;
        let mut out = Vec::new();
        out.extend((part.chunks.len() as u64).to_le_bytes());
        for c in &part.chunks {
            put_key(&mut out, c.key);
            out.extend(c.points.to_le_bytes());
            out.extend(c.bytes.to_le_bytes());
        }
        out.extend((part.top.len() as u64).to_le_bytes());
        for n in &part.top {
            put_key(&mut out, n.key);
            out.extend((n.points.len() as u64).to_le_bytes());
            for p in &n.points {
                out.extend(p.code.to_le_bytes());
                out.extend(p.index.to_le_bytes());
                put_point(&mut out, &p.point);
            }
        }
        out.extend((part.spilled.len() as u64).to_le_bytes());
        for n in &part.spilled {
            put_key(&mut out, n.key);
            out.extend((n.points.len() as u64).to_le_bytes());
            for p in &n.points {
                put_point(&mut out, p);
            }
        }
        out.extend(index_offset.to_le_bytes());
        out.extend(PART_END);
        w.write_all(&out)?;
        index = Some(part);
        Ok(())
    })?;
    Ok(index.expect("written"))
}

/// A part file, its index read.
#[derive(Clone, Debug, PartialEq)]
pub struct PartFile {
    pub path: PathBuf,
    pub index: PartIndex,
}

fn read_key(r: &mut ByteReader) -> Result<NodeKey> {
    Ok(NodeKey {
        level: r.u32()?,
        x: r.u32()?,
        y: r.u32()?,
        z: r.u32()?,
    })
}

fn read_point(r: &mut ByteReader) -> Result<StoredPoint> {
    Ok(StoredPoint {
        xyz: [r.i32()?, r.i32()?, r.i32()?],
        rgb: r.take()?,
    })
}

/// Reads the index of the part at `path`, refusing one made for another `key` or damaged.
pub fn read_part(path: &Path, key: u64) -> Result<PartFile> {
    let io = |e| IoError::io(path, e);
    let mut f = std::fs::File::open(path).map_err(io)?;
    let len = f.metadata().map_err(io)?.len();
    if len < PART_HEADER_LEN + PART_TRAILER_LEN {
        return Err(IoError::format(path, "not a COPC part: too short"));
    }
    let mut head = [0u8; PART_HEADER_LEN as usize];
    f.read_exact(&mut head).map_err(io)?;
    let mut r = ByteReader::new(path, &head);
    if &r.take::<8>()? != PART_MAGIC {
        return Err(IoError::format(path, "not a COPC part"));
    }
    let made_for = r.u64()?;
    if made_for != key {
        return Err(IoError::format(
            path,
            format!("a COPC part made for other points (key {made_for:016x}, {key:016x} now)"),
        ));
    }
    let split = r.u32()?;
    f.seek(SeekFrom::Start(len - PART_TRAILER_LEN))
        .map_err(io)?;
    let mut tail = [0u8; PART_TRAILER_LEN as usize];
    f.read_exact(&mut tail).map_err(io)?;
    let mut r = ByteReader::new(path, &tail);
    let index_offset = r.u64()?;
    if &r.take::<8>()? != PART_END || index_offset < PART_HEADER_LEN {
        return Err(IoError::format(path, "COPC part cut short"));
    }
    let mut bytes = Vec::new();
    f.seek(SeekFrom::Start(index_offset)).map_err(io)?;
    f.take(len.saturating_sub(index_offset + PART_TRAILER_LEN))
        .read_to_end(&mut bytes)
        .map_err(io)?;
    let mut r = ByteReader::new(path, &bytes);
    let n = r.count(CHUNK_LEN)?;
    let mut chunks = Vec::with_capacity(n);
    for _ in 0..n {
        chunks.push(ChunkInfo {
            key: read_key(&mut r)?,
            points: r.u64()?,
            bytes: r.u64()?,
        });
    }
    let n = r.count(KEY_LEN + 8)?;
    let mut top = Vec::with_capacity(n);
    for _ in 0..n {
        let key = read_key(&mut r)?;
        let m = r.count(TOP_POINT_LEN)?;
        let mut points = Vec::with_capacity(m);
        for _ in 0..m {
            points.push(TopPoint {
                code: r.u64()?,
                index: r.u32()?,
                point: read_point(&mut r)?,
            });
        }
        top.push(Node { key, points });
    }
    let n = r.count(KEY_LEN + 8)?;
    let mut spilled = Vec::with_capacity(n);
    for _ in 0..n {
        let key = read_key(&mut r)?;
        let m = r.count(STORED_POINT_LEN)?;
        let points = (0..m)
            .map(|_| read_point(&mut r))
            .collect::<Result<Vec<_>>>()?;
        spilled.push(Node { key, points });
    }
    let body: u64 = chunks.iter().map(|c| c.bytes).sum();
    if PART_HEADER_LEN + body != index_offset {
        return Err(IoError::format(
            path,
            "COPC part: its chunks do not fill the space before its index",
        ));
    }
    Ok(PartFile {
        path: path.to_path_buf(),
        index: PartIndex {
            split,
            chunks,
            top,
            spilled,
        },
    })
}

/// Where a chunk of the assembled file comes from.
enum Source {
    /// Coded by the assembly (a node above the split): its place in the coded list.
    Coded(usize),
    /// Copied from part `part` at byte `at`.
    Part { part: usize, at: u64 },
}

/// Writes the COPC file at `path` (atomic) from parts that together hold every point of the
/// frame once: the nodes above the split merged, folded and coded here, every other chunk
/// copied from its part. The bytes [`super::write_copc`] writes for the whole cloud.
pub fn assemble_copc(
    path: &Path,
    frame: &CopcFrame,
    wkt: &str,
    parts: &[PartFile],
) -> Result<super::CopcSummary> {
    let refuse = |m: String| IoError::format(path, format!("COPC parts: {m}"));
    let split = parts.first().map_or(0, |p| p.index.split);
    if let Some(p) = parts.iter().find(|p| p.index.split != split) {
        return Err(refuse(format!(
            "{} was split at level {}, the others at {split}",
            p.path.display(),
            p.index.split
        )));
    }
    let layout = frame.layout(path, wkt)?;
    let mut merged: HashMap<NodeKey, Vec<TopPoint>> = HashMap::new();
    for p in parts {
        for n in &p.index.top {
            merged.entry(n.key).or_default().extend(&n.points);
        }
    }
    let mut top: Vec<Node<StoredPoint>> = Vec::with_capacity(merged.len());
    for (key, mut points) in merged {
        // A node's points are in the order of their codes, then indices (the sort of the
        // whole cloud), and a point is in one part only.
        points.sort_unstable_by_key(|p| (p.code, p.index));
        let mut indices: Vec<u32> = points.iter().map(|p| p.index).collect();
        indices.sort_unstable();
        if let Some(w) = indices.windows(2).find(|w| w[0] == w[1]) {
            return Err(refuse(format!("point {} is in two parts", w[0])));
        }
        top.push(Node {
            key,
            points: points.into_iter().map(|p| p.point).collect(),
        });
    }
    let spilled: Vec<Node<StoredPoint>> = parts
        .iter()
        .flat_map(|p| p.index.spilled.iter().cloned())
        .collect();
    let kept_roots: Vec<NodeKey> = parts
        .iter()
        .flat_map(|p| p.index.chunks.iter())
        .filter(|c| c.key.level == split)
        .map(|c| c.key)
        .collect();
    let top = fold_top(top, spilled, &kept_roots);
    let coder = layout.coder();
    let coded: Vec<std::io::Result<Vec<u8>>> = top
        .par_iter()
        .map(|n| {
            coder.compress_chunk(n.points.iter().map(|p| PointRecord {
                xyz: p.xyz,
                rgb: frame.has_color.then_some(p.rgb),
            }))
        })
        .collect();
    let mut coded_chunks = Vec::with_capacity(coded.len());
    for c in coded {
        coded_chunks.push(c.map_err(|e| IoError::io(path, e))?);
    }
    let mut order: Vec<(ChunkInfo, Source)> = top
        .iter()
        .zip(&coded_chunks)
        .enumerate()
        .map(|(i, (n, c))| {
            let info = ChunkInfo {
                key: n.key,
                points: n.points.len() as u64,
                bytes: c.len() as u64,
            };
            (info, Source::Coded(i))
        })
        .collect();
    for (k, p) in parts.iter().enumerate() {
        let mut at = PART_HEADER_LEN;
        for c in &p.index.chunks {
            order.push((*c, Source::Part { part: k, at }));
            at += c.bytes;
        }
    }
    order.sort_by_key(|(c, _)| c.key.file_order());
    if let Some(w) = order.windows(2).find(|w| w[0].0.key == w[1].0.key) {
        return Err(refuse(format!("node {:?} is in two parts", w[0].0.key)));
    }
    let held: u64 = order.iter().map(|(c, _)| c.points).sum();
    if held != frame.points {
        return Err(refuse(format!(
            "they hold {held} points, the cloud {}",
            frame.points
        )));
    }
    let chunks: Vec<ChunkInfo> = order.iter().map(|(c, _)| *c).collect();
    let entries = entries_from(&chunks, layout.first_chunk_offset());
    let mut files = parts
        .iter()
        .map(|p| std::fs::File::open(&p.path).map_err(|e| IoError::io(&p.path, e)))
        .collect::<Result<Vec<_>>>()?;
    let mut bytes = 0;
    crate::atomic::write_atomic_seekable(path, |w| {
        layout.write_prefix(w, None)?;
        for (c, source) in &order {
            match *source {
                Source::Coded(i) => w.write_all(&coded_chunks[i])?,
                Source::Part { part, at } => {
                    let f = &mut files[part];
                    f.seek(SeekFrom::Start(at))?;
                    let copied = std::io::copy(&mut f.take(c.bytes), w)?;
                    if copied != c.bytes {
                        return Err(std::io::Error::other(format!(
                            "{}: cut short",
                            parts[part].path.display()
                        )));
                    }
                }
            }
        }
        bytes = write_tail(w, &layout, &entries)?;
        Ok(())
    })?;
    Ok(super::CopcSummary {
        points: frame.points,
        nodes: entries.len(),
        deepest_level: entries.last().map_or(0, |e| e.key.level),
        root_spacing: frame.cube.root_spacing(),
        cube: frame.cube,
        bytes,
    })
}
