//! The COPC hierarchy EVLR: where each node's chunk is.

use super::octree::NodeKey;
use crate::las14::{fixed, COPC_USER_ID, ENTRY_LEN, EVLR_HEADER_LEN, HIERARCHY_RECORD_ID};

/// Where a node's chunk is.
pub struct Entry {
    pub key: NodeKey,
    pub offset: u64,
    pub bytes: u64,
    pub points: u64,
}

/// The hierarchy EVLR: one page with an entry per node (key, chunk offset and size, points).
pub fn hierarchy_evlr(entries: &[Entry]) -> std::io::Result<Vec<u8>> {
    let mut data = Vec::with_capacity(entries.len() * ENTRY_LEN as usize);
    for e in entries {
        for v in [e.key.level, e.key.x, e.key.y, e.key.z] {
            data.extend((v as i32).to_le_bytes());
        }
        data.extend(e.offset.to_le_bytes());
        let small = |v: u64, what: &str| {
            i32::try_from(v).map_err(|_| {
                std::io::Error::other(format!("a node's {what} ({v}) is over the COPC limit"))
            })
        };
        data.extend(small(e.bytes, "chunk size")?.to_le_bytes());
        data.extend(small(e.points, "point count")?.to_le_bytes());
    }
    let mut out = Vec::with_capacity(EVLR_HEADER_LEN as usize + data.len());
    las::raw::Vlr {
        reserved: 0,
        user_id: fixed(COPC_USER_ID),
        record_id: HIERARCHY_RECORD_ID,
        record_length_after_header: las::raw::vlr::RecordLength::Evlr(data.len() as u64),
        description: fixed("EPT hierarchy"),
        data,
    }
    .write_to(&mut out)
    .map_err(std::io::Error::other)?;
    Ok(out)
}
