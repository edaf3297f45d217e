//! A deterministic file put together from parts, for checking the LAZ writer against another
//! decoder (the test and the LASzip oracle, `scripts/make_laz_parts_fixture.py`, write exactly
//! these bytes).

use super::{compress_part, write_laz_from_parts};
use crate::copc::{check_cloud, check_wkt};
use crate::error::Result;
use std::path::{Path, PathBuf};

/// The check files: file name, with colours or not.
pub const CHECK_FILES: [(&str, bool); 2] = [("parts_rgb.laz", true), ("parts_plain.laz", false)];

/// The check cloud's segments (tile rows: one over two chunks, one of a single point), and
/// the parts they are coded in (segments per part).
pub const CHECK_SEGMENTS: [usize; 4] = [70_000, 1, 40_000, 39_999];
pub const CHECK_PARTS: [usize; 3] = [1, 2, 1];

/// The LAS offsets of the check files (UTM 32N, metres).
pub const CHECK_OFFSETS: [f64; 3] = [391_300.0, 4_991_700.0, 250.0];

/// Codes the COPC check cloud ([`check_cloud`]) in [`CHECK_PARTS`] parts, each into its own
/// file in `dir`, and puts `name` together from them. Returns its path.
pub fn write_check_file(dir: &Path, name: &str, rgb: bool) -> Result<PathBuf> {
    let n: usize = CHECK_SEGMENTS.iter().sum();
    let (points, colors) = check_cloud(n);
    let mut parts = Vec::new();
    let (mut seg, mut start) = (0, 0);
    for (k, &count) in CHECK_PARTS.iter().enumerate() {
        let segments = &CHECK_SEGMENTS[seg..seg + count];
        let end = start + segments.iter().sum::<usize>();
        let file = dir.join(format!("{name}.part{k}"));
        let (part, bytes) = compress_part(
            &file,
            &points[start..end],
            rgb.then(|| &colors[start..end]),
            CHECK_OFFSETS,
            segments,
        )?;
        crate::atomic::write_atomic(&file, &bytes)?;
        parts.push((file, part));
        (seg, start) = (seg + count, end);
    }
    let path = dir.join(name);
    write_laz_from_parts(&path, &parts, &check_wkt())?;
    for (file, _) in &parts {
        std::fs::remove_file(file).map_err(|e| crate::error::IoError::io(file, e))?;
    }
    Ok(path)
}
