//! A LAZ file whose chunks can be compressed apart and put together: `points.laz` of a run,
//! coded by one process or band by band by separate tasks, the same bytes either way.
//!
//! The points come in segments (a fused cloud's tile rows, in order); each segment is cut into
//! chunks of [`CHUNK_POINTS`] (its last one shorter), so the chunks of a run of whole segments
//! do not depend on who codes them. The LAS offsets are fixed before any point is seen (the
//! caller's, for a run the UTM coordinates of its origin to the metre), so a part is coded
//! without knowing the others; the header's bounds are the union of the parts' extents.
//! Layout: [`crate::las14`] (LAS 1.4, point format 7 or 6, variable-size chunks), no COPC
//! records.

mod check;
pub use check::{write_check_file, CHECK_FILES, CHECK_OFFSETS, CHECK_PARTS, CHECK_SEGMENTS};

use crate::error::{IoError, Result};
use crate::las::LAS_SCALE;
use crate::las14::{Layout, Patch, PointRecord};
use geoff3d_core::enu_utm::EnuToUtm;
use geoff3d_core::utm::UtmZone;
use geoff3d_core::Geodetic;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::io::{Seek, SeekFrom, Write};
use std::ops::Range;
use std::path::{Path, PathBuf};

/// Points per LAZ chunk (the LASzip default) within a segment.
pub const CHUNK_POINTS: usize = 50_000;

/// Chunks coded at once by one process: the raw records and compressed bytes of this many are
/// what is held in memory, whatever the size of the cloud.
const CHUNKS_PER_SLAB: usize = 32;

/// A part of the file: what it was coded with and where its chunks lie in its bytes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LazPart {
    pub offsets: [f64; 3],
    pub has_color: bool,
    /// Points and bytes of each chunk, in order.
    pub chunks: Vec<[u64; 2]>,
    /// The smallest and largest stored coordinate on each axis (integers of 1 mm about the
    /// offsets); `None` for a part without points.
    pub extent: Option<[[i32; 3]; 2]>,
}

impl LazPart {
    pub fn points(&self) -> u64 {
        self.chunks.iter().map(|c| c[0]).sum()
    }

    pub fn bytes(&self) -> u64 {
        self.chunks.iter().map(|c| c[1]).sum()
    }
}

/// LAS offsets for a cloud about `origin` in `zone`: the origin's easting, northing and
/// ellipsoidal height, rounded to the metre (known before any point is fused).
pub fn offsets_at(origin: Geodetic, zone: UtmZone) -> [f64; 3] {
    EnuToUtm::new(origin, zone).exact(&[0.0; 3]).map(f64::round)
}

/// What the header says: the coding and the points' count and extent.
struct Header {
    offsets: [f64; 3],
    has_color: bool,
    points: u64,
    extent: [[i32; 3]; 2],
}

/// Compressed chunks, one after the other.
struct Coded {
    chunks: Vec<[u64; 2]>,
    bytes: Vec<u8>,
}

/// The chunks' point ranges: every segment (lengths, in order) cut into pieces of
/// [`CHUNK_POINTS`].
pub fn chunk_ranges(segments: &[usize]) -> Vec<Range<usize>> {
    let mut out = Vec::new();
    let mut start = 0;
    for &len in segments {
        let end = start + len;
        let mut a = start;
        while a < end {
            let b = (a + CHUNK_POINTS).min(end);
            out.push(a..b);
            a = b;
        }
        start = end;
    }
    out
}

/// A coordinate as stored (1 mm about the offset), `None` where an i32 cannot hold it.
fn quantise(p: &[f64; 3], offsets: &[f64; 3]) -> Option<[i32; 3]> {
    let mut q = [0i32; 3];
    for k in 0..3 {
        let v = crate::las::scaled(p[k], offsets[k]);
        if !(v.abs() <= i32::MAX as f64) {
            return None;
        }
        q[k] = v as i32;
    }
    Some(q)
}

fn widen(a: Option<[[i32; 3]; 2]>, b: Option<[[i32; 3]; 2]>) -> Option<[[i32; 3]; 2]> {
    match (a, b) {
        (Some(a), Some(b)) => Some([
            std::array::from_fn(|k| a[0][k].min(b[0][k])),
            std::array::from_fn(|k| a[1][k].max(b[1][k])),
        ]),
        (a, None) => a,
        (None, b) => b,
    }
}

/// Refuses inputs the file cannot hold: lengths that disagree, a coordinate that is not
/// finite or lies over 2,147 km from the offsets. Returns the points' stored extent.
fn check_points(
    path: &Path,
    utm: &[[f64; 3]],
    colors: Option<&[[u8; 3]]>,
    offsets: &[f64; 3],
    segments: &[usize],
) -> Result<Option<[[i32; 3]; 2]>> {
    if segments.iter().sum::<usize>() != utm.len() {
        return Err(IoError::format(
            path,
            format!(
                "segments hold {} points, the cloud {}",
                segments.iter().sum::<usize>(),
                utm.len()
            ),
        ));
    }
    if let Some(c) = colors {
        if c.len() != utm.len() {
            return Err(IoError::format(
                path,
                format!("colors has {} entries for {} points", c.len(), utm.len()),
            ));
        }
    }
    let extent = |part: &[[f64; 3]]| -> std::result::Result<Option<[[i32; 3]; 2]>, ()> {
        let mut e: Option<[[i32; 3]; 2]> = None;
        for p in part {
            let q = quantise(p, offsets).ok_or(())?;
            e = widen(e, Some([q, q]));
        }
        Ok(e)
    };
    utm.par_chunks(CHUNK_POINTS)
        .map(extent)
        .try_reduce(|| None, |a, b| Ok(widen(a, b)))
        .map_err(|()| {
            IoError::format(
                path,
                format!(
                    "a point is not finite or lies over 2,147 km from the LAS offsets {offsets:?}"
                ),
            )
        })
}

/// Codes the chunks at `ranges` (in parallel), in order.
fn code_chunks(
    coder: &crate::las14::PointCoder,
    utm: &[[f64; 3]],
    colors: Option<&[[u8; 3]]>,
    offsets: &[f64; 3],
    ranges: &[Range<usize>],
) -> std::io::Result<Coded> {
    let coded: Vec<std::io::Result<Vec<u8>>> = ranges
        .par_iter()
        .map(|r| {
            let records = r.clone().map(|i| PointRecord {
                // In range: `check_points` refused what an i32 cannot hold.
                xyz: quantise(&utm[i], offsets).unwrap_or_default(),
                rgb: colors.map(|c| c[i]),
            });
            coder.compress_chunk(records)
        })
        .collect();
    let mut out = Coded {
        chunks: Vec::with_capacity(ranges.len()),
        bytes: Vec::new(),
    };
    for (r, chunk) in ranges.iter().zip(coded) {
        let chunk = chunk?;
        out.chunks.push([r.len() as u64, chunk.len() as u64]);
        out.bytes.extend_from_slice(&chunk);
    }
    Ok(out)
}

fn coder(path: &Path, has_color: bool) -> Result<crate::las14::PointCoder> {
    crate::las14::PointCoder::new(has_color).map_err(|m| IoError::format(path, m))
}

/// Compresses points (projected coordinates, metres) in `segments` as one part of a LAZ file
/// coded with `offsets`; `path` is the part's file, named in errors. Returns the part and its
/// bytes.
pub fn compress_part(
    path: &Path,
    utm: &[[f64; 3]],
    colors: Option<&[[u8; 3]]>,
    offsets: [f64; 3],
    segments: &[usize],
) -> Result<(LazPart, Vec<u8>)> {
    let extent = check_points(path, utm, colors, &offsets, segments)?;
    let coder = coder(path, colors.is_some())?;
    let coded = code_chunks(&coder, utm, colors, &offsets, &chunk_ranges(segments))
        .map_err(|e| IoError::io(path, e))?;
    Ok((
        LazPart {
            offsets,
            has_color: colors.is_some(),
            chunks: coded.chunks,
            extent,
        },
        coded.bytes,
    ))
}

/// Writes the whole cloud as a LAZ file in this process, a slab of chunks at a time: the same
/// bytes as its segments compressed as parts and put together by [`write_laz_from_parts`].
pub fn write_laz(
    path: &Path,
    utm: &[[f64; 3]],
    colors: Option<&[[u8; 3]]>,
    offsets: [f64; 3],
    segments: &[usize],
    wkt: &str,
) -> Result<()> {
    let extent = check_points(path, utm, colors, &offsets, segments)?
        .ok_or_else(|| IoError::format(path, "LAZ: no points to write"))?;
    let header = Header {
        offsets,
        has_color: colors.is_some(),
        points: utm.len() as u64,
        extent,
    };
    let coder = coder(path, colors.is_some())?;
    let ranges = chunk_ranges(segments);
    let slabs = ranges
        .chunks(CHUNKS_PER_SLAB)
        .map(|slab| code_chunks(&coder, utm, colors, &offsets, slab));
    write_file(path, &header, wkt, slabs)
}

/// Puts a LAZ file together from its parts' files, in order (each written with
/// [`compress_part`]; `parts` pairs a file with what its compression returned).
pub fn write_laz_from_parts(path: &Path, parts: &[(PathBuf, LazPart)], wkt: &str) -> Result<()> {
    let Some((_, first)) = parts.first() else {
        return Err(IoError::format(path, "LAZ: no parts to put together"));
    };
    for (file, part) in parts {
        if part.offsets != first.offsets || part.has_color != first.has_color {
            return Err(IoError::format(
                file,
                "a part coded with other offsets or point format than the first",
            ));
        }
        let len = std::fs::metadata(file)
            .map_err(|e| IoError::io(file, e))?
            .len();
        if len != part.bytes() {
            return Err(IoError::format(
                file,
                format!("{len} bytes, its record says {}", part.bytes()),
            ));
        }
    }
    let extent = parts
        .iter()
        .map(|(_, p)| p.extent)
        .fold(None, widen)
        .ok_or_else(|| IoError::format(path, "LAZ: no points to write"))?;
    let header = Header {
        offsets: first.offsets,
        has_color: first.has_color,
        points: parts.iter().map(|(_, p)| p.points()).sum(),
        extent,
    };
    let coded = parts.iter().map(|(file, part)| {
        let bytes = std::fs::read(file)
            .map_err(|e| std::io::Error::other(format!("{}: {e}", file.display())))?;
        Ok(Coded {
            chunks: part.chunks.clone(),
            bytes,
        })
    });
    write_file(path, &header, wkt, coded)
}

/// The file: header and VLRs, the coded chunks as they come, the chunk table; the chunk
/// table's offset is patched in at the end. Atomic.
fn write_file(
    path: &Path,
    header: &Header,
    wkt: &str,
    coded: impl Iterator<Item = std::io::Result<Coded>>,
) -> Result<()> {
    let [lo, hi] = header.extent;
    let stored = |q: &[i32; 3]| -> [f64; 3] {
        std::array::from_fn(|k| header.offsets[k] + f64::from(q[k]) * LAS_SCALE)
    };
    let layout = Layout::new(
        header.points,
        header.has_color,
        header.offsets,
        [stored(&lo), stored(&hi)],
        None,
        wkt,
    )
    .map_err(|m| IoError::format(path, format!("LAZ: {m}")))?;
    crate::atomic::write_atomic_seekable(path, |w| {
        layout.write_prefix(w, None)?;
        let mut table = laz::laszip::ChunkTable::with_capacity(0);
        let mut at = layout.first_chunk_offset();
        let mut points = 0;
        for c in coded {
            let c = c?;
            let claimed: u64 = c.chunks.iter().map(|c| c[1]).sum();
            if claimed != c.bytes.len() as u64 {
                return Err(std::io::Error::other(format!(
                    "chunks of {claimed} bytes in {} bytes",
                    c.bytes.len()
                )));
            }
            w.write_all(&c.bytes)?;
            for &[n, bytes] in &c.chunks {
                table.push(laz::laszip::ChunkTableEntry {
                    point_count: n,
                    byte_count: bytes,
                });
                points += n;
                at += bytes;
            }
        }
        if points != header.points {
            return Err(std::io::Error::other(format!(
                "the chunks hold {points} points, the header says {}",
                header.points
            )));
        }
        let chunk_table_offset = at;
        table.write_to(&mut *w, layout.laz_vlr())?;
        let end = w.stream_position()?;
        w.seek(SeekFrom::Start(0))?;
        layout.write_prefix(
            w,
            Some(Patch {
                chunk_table_offset,
                ..Patch::default()
            }),
        )?;
        w.seek(SeekFrom::Start(end))?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::las::read_las;

    const WKT: &str = "PROJCS[\"WGS 84 / UTM zone 32N\"]";

    /// Points of a survey near Turin (UTM 32N), in rows of a few metres, with colours.
    fn survey(n: usize) -> (Vec<[f64; 3]>, Vec<[u8; 3]>, [f64; 3]) {
        let origin = Geodetic::new(45.0316, 7.6205, 349.6);
        let zone = UtmZone::for_position(origin.lat, origin.lon);
        let offsets = offsets_at(origin, zone);
        let utm = (0..n)
            .map(|i| {
                let t = i as f64;
                [
                    offsets[0] + (t * 0.37) % 180.0 - 90.0,
                    offsets[1] + t * 0.001 - 40.0,
                    offsets[2] + (t * 0.013).sin() * 12.0,
                ]
            })
            .collect();
        let colors = (0..n).map(|i| [i as u8, (i / 7) as u8, 200]).collect();
        (utm, colors, offsets)
    }

    /// The whole file written at once, and put together from parts of whole segments.
    fn whole_and_assembled(
        dir: &Path,
        utm: &[[f64; 3]],
        colors: Option<&[[u8; 3]]>,
        offsets: [f64; 3],
        parts: &[&[usize]],
    ) -> (Vec<u8>, Vec<u8>) {
        let segments: Vec<usize> = parts.iter().flat_map(|p| p.iter().copied()).collect();
        let whole = dir.join("whole.laz");
        write_laz(&whole, utm, colors, offsets, &segments, WKT).unwrap();
        let mut files = Vec::new();
        let mut start = 0;
        for (k, segs) in parts.iter().enumerate() {
            let end = start + segs.iter().sum::<usize>();
            let file = dir.join(format!("part_{k}.lazpart"));
            let (part, bytes) = compress_part(
                &file,
                &utm[start..end],
                colors.map(|c| &c[start..end]),
                offsets,
                segs,
            )
            .unwrap();
            assert_eq!(part.points(), (end - start) as u64);
            assert_eq!(part.bytes(), bytes.len() as u64);
            std::fs::write(&file, &bytes).unwrap();
            files.push((file, part));
            start = end;
        }
        let assembled = dir.join("assembled.laz");
        write_laz_from_parts(&assembled, &files, WKT).unwrap();
        (
            std::fs::read(&whole).unwrap(),
            std::fs::read(&assembled).unwrap(),
        )
    }

    #[test]
    fn chunks_restart_at_each_segment() {
        let r = chunk_ranges(&[120_000, 3, 50_000]);
        assert_eq!(
            r,
            vec![
                0..50_000,
                50_000..100_000,
                100_000..120_000,
                120_000..120_003,
                120_003..170_003
            ]
        );
        assert!(chunk_ranges(&[]).is_empty());
    }

    #[test]
    fn parts_put_together_are_the_file_written_at_once() {
        let dir = tempfile::tempdir().unwrap();
        let (utm, colors, offsets) = survey(131_000);
        // Parts of one and of two segments, a segment over two chunks, an empty part.
        let parts: [&[usize]; 4] = [&[60_000], &[], &[45_000, 1], &[25_999]];
        let (whole, assembled) =
            whole_and_assembled(dir.path(), &utm, Some(&colors), offsets, &parts);
        assert_eq!(whole, assembled);
        let (whole, assembled) = whole_and_assembled(dir.path(), &utm, None, offsets, &parts);
        assert_eq!(whole, assembled);
    }

    #[test]
    fn the_file_reads_back_within_the_millimetre_in_point_format_7() {
        let dir = tempfile::tempdir().unwrap();
        let (utm, colors, offsets) = survey(70_000);
        let path = dir.path().join("points.laz");
        write_laz(&path, &utm, Some(&colors), offsets, &[30_000, 40_000], WKT).unwrap();
        let back = read_las(&path).unwrap();
        assert_eq!(back.len(), utm.len());
        for (a, b) in back.points.iter().zip(&utm) {
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() <= 0.5e-3, "{a:?} {b:?}");
            }
        }
        assert_eq!(back.colors.as_deref(), Some(&colors[..]));
        let reader = las::Reader::from_path(&path).unwrap();
        let h = reader.header();
        assert_eq!(h.point_format().to_u8().unwrap(), 7);
        assert!(h.point_format().is_compressed);
        assert_eq!((h.version().major, h.version().minor), (1, 4));
        assert_eq!(h.number_of_points(), utm.len() as u64);
        let b = h.bounds();
        let lo = |k: usize| utm.iter().map(|p| p[k]).fold(f64::MAX, f64::min);
        let hi = |k: usize| utm.iter().map(|p| p[k]).fold(f64::MIN, f64::max);
        for (got, want) in [
            (b.min.x, lo(0)),
            (b.min.y, lo(1)),
            (b.min.z, lo(2)),
            (b.max.x, hi(0)),
            (b.max.y, hi(1)),
            (b.max.z, hi(2)),
        ] {
            assert!((got - want).abs() <= 0.5e-3, "{got} {want}");
        }
        assert_eq!(h.transforms().x.offset, offsets[0]);
        let wkt = h
            .all_vlrs()
            .find(|v| v.record_id == 2112)
            .map(|v| v.data.clone())
            .unwrap();
        assert_eq!(wkt, [WKT.as_bytes(), &[0]].concat());
    }

    #[test]
    fn what_the_file_cannot_hold_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("points.laz");
        let (mut utm, _, offsets) = survey(10);
        utm[3][0] = offsets[0] + 3.0e6;
        let err = write_laz(&path, &utm, None, offsets, &[10], WKT).unwrap_err();
        assert!(err.to_string().contains("2,147 km"), "{err}");
        utm[3][0] = f64::NAN;
        assert!(compress_part(&path, &utm, None, offsets, &[10]).is_err());
        let (utm, colors, _) = survey(10);
        let err = write_laz(&path, &utm, None, offsets, &[4, 5], WKT).unwrap_err();
        assert!(err.to_string().contains("segments hold 9 points"), "{err}");
        let err = write_laz(&path, &utm, Some(&colors[..9]), offsets, &[10], WKT).unwrap_err();
        assert!(err.to_string().contains("colors has 9"), "{err}");
        let err = write_laz(&path, &[], None, offsets, &[], WKT).unwrap_err();
        assert!(err.to_string().contains("no points"), "{err}");
        assert!(!path.exists());
    }

    #[test]
    fn parts_that_do_not_belong_together_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let (utm, colors, offsets) = survey(200);
        let write = |name: &str, range: Range<usize>, offsets: [f64; 3], color: bool| {
            let file = dir.path().join(name);
            let (part, bytes) = compress_part(
                &file,
                &utm[range.clone()],
                color.then(|| &colors[range.clone()]),
                offsets,
                &[range.len()],
            )
            .unwrap();
            std::fs::write(&file, bytes).unwrap();
            (file, part)
        };
        let out = dir.path().join("points.laz");
        let a = write("a.lazpart", 0..100, offsets, true);
        let moved = write(
            "b.lazpart",
            100..200,
            [offsets[0] + 1.0, offsets[1], offsets[2]],
            true,
        );
        let err = write_laz_from_parts(&out, &[a.clone(), moved], WKT).unwrap_err();
        assert!(err.to_string().contains("b.lazpart"), "{err}");
        assert!(err.to_string().contains("other offsets"), "{err}");
        let grey = write("c.lazpart", 100..200, offsets, false);
        assert!(write_laz_from_parts(&out, &[a.clone(), grey], WKT).is_err());
        let cut = write("d.lazpart", 100..200, offsets, true);
        let bytes = std::fs::read(&cut.0).unwrap();
        std::fs::write(&cut.0, &bytes[..bytes.len() - 1]).unwrap();
        let err = write_laz_from_parts(&out, &[a.clone(), cut], WKT).unwrap_err();
        assert!(err.to_string().contains("d.lazpart"), "{err}");
        assert!(err.to_string().contains("its record says"), "{err}");
        let gone = (dir.path().join("gone.lazpart"), a.1.clone());
        assert!(write_laz_from_parts(&out, &[a, gone], WKT).is_err());
        assert!(write_laz_from_parts(&out, &[], WKT).is_err());
        assert!(!out.exists());
    }
}
