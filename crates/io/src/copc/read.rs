//! A COPC reader the way a streaming client uses the file: the header, the COPC info VLR at
//! its fixed place, the hierarchy pages, then every node's chunk decoded on its own from the
//! offset and size its entry gives (no chunk table, no sequential LAZ stream). It checks what
//! the format requires on the way, so the tests can hold a written file to COPC 1.0.

use super::octree::{Cube, NodeKey};
use crate::error::{IoError, Result};
use crate::las14::{COPC_USER_ID, HIERARCHY_RECORD_ID, INFO_RECORD_ID};
use laz::record::{LayeredPointRecordDecompressor, RecordDecompressor};
use std::io::Cursor;
use std::path::Path;

/// Byte at which the COPC info record must start: header (375) + VLR header (54).
const INFO_AT: usize = 429;

/// One node as read back.
#[derive(Clone, Debug, PartialEq)]
pub struct CopcNode {
    pub key: NodeKey,
    pub points: Vec<[f64; 3]>,
    /// 16-bit colours, when the point format has them.
    pub colors: Option<Vec<[u16; 3]>>,
}

/// A COPC file as read back.
#[derive(Clone, Debug, PartialEq)]
pub struct CopcFile {
    pub cube: Cube,
    pub spacing: f64,
    pub point_count: u64,
    pub point_format: u8,
    pub wkt: String,
    pub nodes: Vec<CopcNode>,
}

fn le<const N: usize>(b: &[u8], at: usize) -> Option<[u8; N]> {
    b.get(at..at + N)?.try_into().ok()
}
fn f64_at(b: &[u8], at: usize) -> Option<f64> {
    le(b, at).map(f64::from_le_bytes)
}
fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    le(b, at).map(u64::from_le_bytes)
}
fn i32_at(b: &[u8], at: usize) -> Option<i32> {
    le(b, at).map(i32::from_le_bytes)
}
fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    le(b, at).map(u16::from_le_bytes)
}

fn user_id(v: &las::raw::Vlr) -> String {
    String::from_utf8_lossy(&v.user_id)
        .trim_end_matches('\0')
        .to_string()
}

/// Reads a whole COPC file (held in memory; a test and inspection tool, not a viewer).
pub fn read_copc(path: &Path) -> Result<CopcFile> {
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    let bad = |m: String| IoError::format(path, format!("COPC: {m}"));
    let header = las::raw::Header::read_from(Cursor::new(&bytes))
        .map_err(|e| bad(format!("header: {e}")))?;
    if (header.version.major, header.version.minor) != (1, 4) {
        return Err(bad(format!("LAS {} (COPC is LAS 1.4)", header.version)));
    }
    let point_format = header.point_data_record_format & 0x3f;
    if header.point_data_record_format & 0x80 == 0 || !(6..=8).contains(&point_format) {
        return Err(bad(format!(
            "point format byte {} (COPC: LAZ-compressed 6, 7 or 8)",
            header.point_data_record_format
        )));
    }
    let mut at = usize::from(header.header_size);
    let mut vlrs = Vec::new();
    for _ in 0..header.number_of_variable_length_records {
        let slice = bytes
            .get(at..)
            .ok_or_else(|| bad("VLRs past the end".into()))?;
        let vlr = las::raw::Vlr::read_from(slice, false).map_err(|e| bad(format!("VLR: {e}")))?;
        at += 54 + vlr.data.len();
        vlrs.push(vlr);
    }
    let info = vlrs
        .first()
        .filter(|v| user_id(v) == COPC_USER_ID && v.record_id == INFO_RECORD_ID)
        .ok_or_else(|| bad("the first VLR is not the COPC info record".into()))?;
    if usize::from(header.header_size) + 54 != INFO_AT || info.data.len() != 160 {
        return Err(bad(
            "the COPC info record is not at byte 429 or not 160 bytes".into(),
        ));
    }
    let d = &info.data;
    let field = |i: usize| f64_at(d, 8 * i).unwrap_or(f64::NAN);
    let cube = Cube {
        center: [field(0), field(1), field(2)],
        halfsize: field(3),
    };
    let spacing = field(4);
    let (root_offset, root_size) = (u64_at(d, 40).unwrap_or(0), u64_at(d, 48).unwrap_or(0));
    let laz_vlr = vlrs
        .iter()
        .find(|v| user_id(v) == laz::LazVlr::USER_ID && v.record_id == laz::LazVlr::RECORD_ID)
        .ok_or_else(|| bad("no LASzip VLR".into()))?;
    let laz = laz::LazVlr::from_buffer(&laz_vlr.data).map_err(|e| bad(format!("LASzip: {e}")))?;
    if !laz.uses_variable_size_chunks() {
        return Err(bad("LAZ chunks are fixed-size (COPC: variable)".into()));
    }
    let wkt = vlrs
        .iter()
        .find(|v| user_id(v) == "LASF_Projection" && v.record_id == 2112)
        .map(|v| {
            String::from_utf8_lossy(&v.data)
                .trim_end_matches('\0')
                .to_string()
        })
        .ok_or_else(|| bad("no WKT CRS VLR".into()))?;
    let evlr = header
        .evlr
        .filter(|e| e.number_of_evlrs > 0)
        .ok_or_else(|| bad("no EVLR (the hierarchy)".into()))?;
    let mut at = evlr.start_of_first_evlr as usize;
    let mut hierarchy = None;
    for _ in 0..evlr.number_of_evlrs {
        let slice = bytes
            .get(at..)
            .ok_or_else(|| bad("EVLRs past the end".into()))?;
        let v = las::raw::Vlr::read_from(slice, true).map_err(|e| bad(format!("EVLR: {e}")))?;
        if user_id(&v) == COPC_USER_ID && v.record_id == HIERARCHY_RECORD_ID {
            hierarchy = Some(at + 60);
        }
        at += 60 + v.data.len();
    }
    let hierarchy = hierarchy.ok_or_else(|| bad("no hierarchy EVLR".into()))?;
    if root_offset as usize != hierarchy {
        return Err(bad(format!(
            "the info's root page offset {root_offset} is not the hierarchy's {hierarchy}"
        )));
    }
    let record_len = usize::from(header.point_data_record_length);
    let scale = [
        header.x_scale_factor,
        header.y_scale_factor,
        header.z_scale_factor,
    ];
    let offset = [header.x_offset, header.y_offset, header.z_offset];
    let mut nodes = Vec::new();
    let mut pages = vec![(root_offset as usize, root_size as usize)];
    while let Some((page, size)) = pages.pop() {
        let data = bytes
            .get(page..page + size)
            .ok_or_else(|| bad(format!("hierarchy page at {page} past the end")))?;
        for e in data.chunks_exact(32) {
            let key = [0, 4, 8, 12].map(|o| i32_at(e, o).unwrap_or(-1));
            let (off, size, count) = (
                u64_at(e, 16).unwrap_or(0) as usize,
                i32_at(e, 24).unwrap_or(0),
                i32_at(e, 28).unwrap_or(0),
            );
            if key.iter().any(|&k| k < 0) {
                return Err(bad(format!("negative node key {key:?}")));
            }
            let key = NodeKey {
                level: key[0] as u32,
                x: key[1] as u32,
                y: key[2] as u32,
                z: key[3] as u32,
            };
            if count == -1 {
                pages.push((off, size.max(0) as usize));
                continue;
            }
            let count = count.max(0) as usize;
            let chunk = bytes
                .get(off..off + size.max(0) as usize)
                .ok_or_else(|| bad(format!("node {key:?}: chunk past the end")))?;
            let mut decoder = LayeredPointRecordDecompressor::new(Cursor::new(chunk));
            decoder
                .set_fields_from(laz.items())
                .map_err(|e| bad(e.to_string()))?;
            let mut raw = vec![0u8; count * record_len];
            decoder
                .decompress_many(&mut raw)
                .map_err(|e| bad(format!("node {key:?}: {e}")))?;
            let points = raw
                .chunks_exact(record_len)
                .map(|r| {
                    std::array::from_fn(|k| {
                        offset[k] + f64::from(i32_at(r, 4 * k).unwrap_or(0)) * scale[k]
                    })
                })
                .collect();
            let colors = (point_format != 6).then(|| {
                raw.chunks_exact(record_len)
                    .map(|r| std::array::from_fn(|k| u16_at(r, 30 + 2 * k).unwrap_or(0)))
                    .collect()
            });
            nodes.push(CopcNode {
                key,
                points,
                colors,
            });
        }
    }
    nodes.sort_by_key(|n| n.key);
    Ok(CopcFile {
        cube,
        spacing,
        point_count: header.large_file.map_or(0, |l| l.number_of_point_records),
        point_format,
        wkt,
        nodes,
    })
}
