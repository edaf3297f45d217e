//! LAS and LAZ point clouds (ASPRS LAS 1.4, LAZ compression chosen by the `.laz` extension),
//! through the `las` crate. Coordinates and RGB colours are read and written; the other LAS
//! fields (intensity, classification, returns) are not used by geoff3d.
//!
//! Two writers share one core: [`write_las`] stores coordinates as they are (no CRS), and
//! [`write_las_utm`] converts a local ENU cloud to UTM and records the zone as an OGC WKT VLR,
//! so GIS tools place the cloud on the map without a side-car file.

use crate::error::{IoError, Result};
use crate::ply::PointCloud;
use geoff3d_core::enu_utm::EnuToUtm;
use geoff3d_core::utm::UtmZone;
use geoff3d_core::Geodetic;
use rayon::prelude::*;
use std::path::Path;

/// Coordinates are stored as integers times this scale (LAS convention): 1 mm.
pub const LAS_SCALE: f64 = 0.001;

/// Points converted per rayon task in [`write_las_utm`]: large enough to amortise scheduling,
/// small enough to balance a 10M-point cloud over all cores.
const UTM_CHUNK: usize = 16 * 1024;

/// Points per LAZ chunk (the LASzip default, which the writer uses).
const LAZ_CHUNK_POINTS: usize = 50_000;

/// Points handed to the LAZ writer at once: whole chunks, a few per thread.
const LAZ_SLAB: usize = 32 * LAZ_CHUNK_POINTS;

fn las_err(path: &Path, e: las::Error) -> IoError {
    IoError::format(path, format!("LAS/LAZ: {e}"))
}

/// Points decoded per batch by [`read_las`]: the buffer is sized by the batch, not by the
/// header's point count, so a header that lies about the count cannot make it huge.
const READ_BATCH: u64 = 64 * 1024;

/// Bytes of an extended VLR header (LAS 1.4): reserved, user id, record id, the u64 length of
/// the record after it, description.
const EVLR_HEADER_LEN: u64 = 60;
/// Offset of the u64 record length in an extended VLR header.
const EVLR_LENGTH_AT: u64 = 20;

/// The point count a LAS 1.4 reader uses: the legacy 32-bit field unless it is zero, else
/// the 64-bit one (the rule of the `las` crate, after LAS 1.4 R15).
fn header_point_count(raw: &las::raw::Header) -> u64 {
    match (raw.number_of_point_records, raw.large_file) {
        (0, Some(large)) => large.number_of_point_records,
        (legacy, _) => u64::from(legacy),
    }
}

fn read_u64_at(file: &mut std::fs::File, at: u64) -> std::io::Result<u64> {
    use std::io::{Read, Seek, SeekFrom};
    let mut b = [0u8; 8];
    file.seek(SeekFrom::Start(at))?;
    file.read_exact(&mut b)?;
    Ok(u64::from_le_bytes(b))
}

/// Refuses a LAZ chunk table that claims more chunks than the file can hold (every chunk
/// starts with one point stored raw): laz reserves memory for every claimed chunk before
/// decoding the first. The table's place is the i64 at the start of the point data, or the
/// last 8 bytes of the file when that one was never filled in (the rule of the laz crate).
fn check_laz_chunk_count(
    file: &mut std::fs::File,
    raw: &las::raw::Header,
    file_len: u64,
    bad: &dyn Fn(String) -> IoError,
) -> Result<()> {
    let data_start = u64::from(raw.offset_to_point_data);
    let past_end = |_| bad("the LAZ chunk table offset is past the end of the file".into());
    let mut table = read_u64_at(file, data_start).map_err(past_end)?;
    if table <= data_start {
        table = read_u64_at(file, file_len.saturating_sub(8)).map_err(past_end)?;
    }
    if table <= data_start || table > i64::MAX as u64 {
        return Ok(()); // no chunk table: the decoder does without
    }
    // The table opens with a u32 version, then the u32 chunk count.
    let Ok(head) = read_u64_at(file, table) else {
        return Ok(()); // past the end: the decoder reports it
    };
    let chunks = head >> 32;
    let smallest_chunk = u64::from(raw.point_data_record_length).max(1);
    if chunks.saturating_mul(smallest_chunk) > file_len {
        return Err(bad(format!(
            "the LAZ chunk table claims {chunks} chunks, more than the {file_len}-byte file holds"
        )));
    }
    Ok(())
}

/// Refuses a header whose sizes cannot be right for the file before the `las` and `laz`
/// crates size anything from them: `las` multiplies the point count by the record length
/// unchecked (an overflow panics) and allocates an extended VLR as long as its header says,
/// `laz` reserves its chunk table as claimed (an absurd size aborts the process).
fn check_header_sizes(path: &Path) -> Result<()> {
    let bad = |m: String| IoError::format(path, format!("LAS/LAZ: {m}"));
    let mut file = std::fs::File::open(path).map_err(|e| IoError::io(path, e))?;
    let file_len = file.metadata().map_err(|e| IoError::io(path, e))?.len();
    let raw = las::raw::Header::read_from(std::io::BufReader::new(&mut file))
        .map_err(|e| las_err(path, e))?;
    let points = header_point_count(&raw);
    let record_len = u64::from(raw.point_data_record_length);
    let end_of_points = points
        .checked_mul(record_len)
        .and_then(|b| b.checked_add(u64::from(raw.offset_to_point_data)))
        .ok_or_else(|| {
            bad(format!(
                "the header claims {points} points of {record_len} bytes"
            ))
        })?;
    let compressed = las::point::Format::new(raw.point_data_record_format)
        .map_err(|e| las_err(path, e))?
        .is_compressed;
    if compressed {
        check_laz_chunk_count(&mut file, &raw, file_len, &bad)?;
    } else if end_of_points > file_len {
        return Err(bad(format!(
            "the header claims {points} points of {record_len} bytes (to byte {end_of_points}) \
             but the file has {file_len} bytes (truncated?)"
        )));
    }
    if let Some(evlr) = raw
        .evlr
        .filter(|e| e.number_of_evlrs > 0 && e.start_of_first_evlr > 0)
    {
        let start = evlr.start_of_first_evlr;
        let len = read_u64_at(&mut file, start.saturating_add(EVLR_LENGTH_AT)).map_err(|_| {
            bad(format!(
                "extended VLR at byte {start} is past the end of the file"
            ))
        })?;
        let end = start.saturating_add(EVLR_HEADER_LEN).saturating_add(len);
        if end > file_len {
            return Err(bad(format!(
                "extended VLR at byte {start} claims {len} bytes but the file has {file_len}"
            )));
        }
    }
    Ok(())
}

/// Read a `.las` or `.laz` file. Colours (16-bit in LAS) are scaled to 8 bits.
pub fn read_las(path: &Path) -> Result<PointCloud> {
    check_header_sizes(path)?;
    // The laz decoder indexes its chunk table and sizes records with what the file says,
    // unchecked, so some corrupt files make it panic rather than fail; for geoff3d those are
    // unreadable files like any other. (The panic hook still prints the panic.)
    std::panic::catch_unwind(|| read_points(path)).unwrap_or_else(|_| {
        Err(IoError::format(
            path,
            "LAS/LAZ: corrupt file (the reader panicked)",
        ))
    })
}

/// The points of a file whose header sizes were checked, decoded a batch at a time.
///
/// LAZ is decoded sequentially: the parallel decoder sizes its buffers from the chunk table's
/// byte and point counts, unchecked, so a corrupt table can make it allocate without bound
/// (an abort, which no caller can recover from).
fn read_points(path: &Path) -> Result<PointCloud> {
    let file = std::fs::File::open(path).map_err(|e| IoError::io(path, e))?;
    let options = las::ReaderOptions::default().with_laz_parallelism(las::LazParallelism::No);
    let mut reader = las::Reader::with_options(std::io::BufReader::new(file), options)
        .map_err(|e| las_err(path, e))?;
    let header = reader.header();
    let has_color = header.point_format().has_color;
    let claimed = usize::try_from(header.number_of_points()).unwrap_or(usize::MAX);
    let file_len = std::fs::metadata(path)
        .map_err(|e| IoError::io(path, e))?
        .len();
    // A compressed point can take less than a byte, but not less than nothing: the file size
    // bounds what is worth reserving.
    let reserve = claimed.min(usize::try_from(file_len).unwrap_or(usize::MAX));
    let mut points = Vec::with_capacity(reserve);
    let mut colors = has_color.then(|| Vec::with_capacity(reserve));
    let mut batch = las::PointDataBuilder::new().for_header(header).build();
    while reader
        .fill_points(READ_BATCH, &mut batch)
        .map_err(|e| las_err(path, e))?
        > 0
    {
        for point in batch.points() {
            let point = point.map_err(|e| las_err(path, e))?;
            points.push([point.x, point.y, point.z]);
            if let Some(colors) = colors.as_mut() {
                let c = point.color.unwrap_or_default();
                // 16-bit channel to 8 bits, rounding (65535 ↦ 255).
                let to8 = |v: u16| ((v as u32 + 128) / 257).min(255) as u8;
                colors.push([to8(c.red), to8(c.green), to8(c.blue)]);
            }
        }
    }
    Ok(PointCloud {
        points,
        colors,
        confidence: None,
        normals: None,
    })
}

/// Write a cloud as LAS 1.4 (`.laz` extension: compressed) with millimetre resolution and
/// the offset at the centre of the extent, so large georeferenced coordinates keep their
/// precision. Point format 2 (with colour) when the cloud has colours, else 0. No CRS is
/// recorded: the coordinates are whatever frame the cloud is in.
pub fn write_las(path: &Path, cloud: &PointCloud) -> Result<()> {
    cloud
        .check_lengths()
        .map_err(|m| IoError::format(path, m))?;
    write_las_with_crs(path, &cloud.points, cloud.colors.as_deref(), None)
}

/// Write a cloud whose coordinates are local ENU about `origin` as LAS/LAZ in the UTM zone of
/// the origin, converting every point in f64 (ENU → geodetic → UTM easting/northing, z =
/// ellipsoidal height), with the CRS recorded as an OGC WKT VLR (LAS 1.4, global encoding WKT
/// bit). Returns the zone used.
///
/// The whole cloud goes into the origin's zone even where it crosses a zone boundary, so the
/// file has one CRS. The vertical is the WGS84 ellipsoidal height, not a geoid (orthometric)
/// height: no geoid model is involved, and the WKT is the horizontal UTM CRS only
/// ([`UtmZone::wkt`]), which leaves the vertical unlabelled, as most LAS writers do.
///
/// The converted coordinates are held in memory once (24 bytes a point) because the header's
/// offset needs the UTM extent before the first point is written. Point formats stay 0/2:
/// LAS 1.4 allows the WKT bit with them, and they keep the file small.
pub fn write_las_utm(path: &Path, cloud_local: &PointCloud, origin: Geodetic) -> Result<UtmZone> {
    let (zone, utm) = cloud_to_utm(path, cloud_local, origin, &[cloud_local.len()])?;
    write_las_utm_points(path, &utm, cloud_local.colors.as_deref(), &zone.wkt())?;
    Ok(zone)
}

/// The cloud (local ENU about `origin`) in the UTM zone of the origin, as [`write_las_utm`]
/// writes it; `path` is the file the points are for, named in the errors.
pub fn cloud_to_utm(
    path: &Path,
    cloud_local: &PointCloud,
    origin: Geodetic,
    segments: &[usize],
) -> Result<(UtmZone, Vec<[f64; 3]>)> {
    cloud_local
        .check_lengths()
        .map_err(|m| IoError::format(path, m))?;
    if !origin.is_valid() {
        return Err(IoError::format(
            path,
            format!("invalid geodetic origin {origin:?}"),
        ));
    }
    let zone = UtmZone::for_position(origin.lat, origin.lon);
    // A non-finite ENU point stays non-finite through the conversion; the core refuses it.
    Ok((
        zone,
        enu_to_utm(&cloud_local.points, origin, zone, segments),
    ))
}

/// Write points already in a UTM zone (easting, northing, height; [`enu_to_utm`]) as LAS/LAZ
/// with that CRS as OGC WKT ([`UtmZone::wkt`], or a compound CRS naming the heights too).
pub fn write_las_utm_points(
    path: &Path,
    utm: &[[f64; 3]],
    colors: Option<&[[u8; 3]]>,
    wkt: &str,
) -> Result<()> {
    write_las_with_crs(path, utm, colors, Some(wkt))
}

/// Local ENU about `origin` to (easting, northing, ellipsoidal height) in `zone`, in parallel,
/// interpolated within nanometres of the exact conversion where points come spatially ordered
/// ([`geoff3d_core::enu_utm`]). The batches are fixed pieces of each segment (lengths, in
/// order: a fused cloud's tile rows), so a point's result depends on its segment alone, not on
/// the threads, nor on whether the segments are converted together or apart. Points beyond the
/// segments make one more.
pub fn enu_to_utm(
    points: &[[f64; 3]],
    origin: Geodetic,
    zone: UtmZone,
    segments: &[usize],
) -> Vec<[f64; 3]> {
    let conv = EnuToUtm::new(origin, zone);
    let mut out = vec![[0.0; 3]; points.len()];
    let mut batches = Vec::new();
    let (mut rest_out, mut rest_in) = (&mut out[..], points);
    for &len in segments {
        let len = len.min(rest_in.len());
        let (o, o_tail) = rest_out.split_at_mut(len);
        let (i, i_tail) = rest_in.split_at(len);
        batches.extend(o.chunks_mut(UTM_CHUNK).zip(i.chunks(UTM_CHUNK)));
        (rest_out, rest_in) = (o_tail, i_tail);
    }
    batches.extend(
        rest_out
            .chunks_mut(UTM_CHUNK)
            .zip(rest_in.chunks(UTM_CHUNK)),
    );
    batches.into_par_iter().for_each(|(out, local)| {
        conv.convert_batch(local, out);
    });
    out
}

/// The smallest and largest coordinate on each axis.
pub type Extent = [[f64; 3]; 2];

/// The extent of nothing: widening it by any extent gives that extent.
pub const EMPTY_EXTENT: Extent = [[f64::INFINITY; 3], [f64::NEG_INFINITY; 3]];

/// Points per task of the extent's parallel fold (fixed: min and max do not round, so the
/// result is the same for any split anyway).
const EXTENT_CHUNK: usize = 64 * 1024;

/// The extent holding both `a` and `b`.
pub fn widen_extent(a: &Extent, b: &Extent) -> Extent {
    [
        std::array::from_fn(|k| a[0][k].min(b[0][k])),
        std::array::from_fn(|k| a[1][k].max(b[1][k])),
    ]
}

/// The points' extent, in parallel; `None` when a coordinate is not finite.
pub fn finite_extent(points: &[[f64; 3]]) -> Option<Extent> {
    let extent_of = |part: &[[f64; 3]]| -> Option<Extent> {
        let mut e = EMPTY_EXTENT;
        for p in part {
            if !p.iter().all(|c| c.is_finite()) {
                return None;
            }
            e = widen_extent(&e, &[*p, *p]);
        }
        Some(e)
    };
    points
        .par_chunks(EXTENT_CHUNK)
        .map(extent_of)
        .reduce(|| Some(EMPTY_EXTENT), |a, b| Some(widen_extent(&a?, &b?)))
}

/// Refuses what LAS cannot store: a colour list of another length, non-finite coordinates.
/// Returns the points' extent, found in the same parallel pass.
pub(crate) fn refuse_unstorable(
    path: &Path,
    points: &[[f64; 3]],
    colors: Option<&[[u8; 3]]>,
) -> Result<Extent> {
    if let Some(c) = colors {
        if c.len() != points.len() {
            return Err(IoError::format(
                path,
                format!("colors has {} entries for {} points", c.len(), points.len()),
            ));
        }
    }
    finite_extent(points)
        .ok_or_else(|| IoError::format(path, "LAS cannot store non-finite coordinates"))
}

/// A coordinate in units of [`LAS_SCALE`] about `offset`, rounded as the `las` crate's
/// transform rounds (every writer here stores coordinates this way).
pub(crate) fn scaled(v: f64, offset: f64) -> f64 {
    ((v - offset) / LAS_SCALE).round()
}

/// The LAS offsets of a cloud of finite points with `extent` ([`refuse_unstorable`]) stored at
/// [`LAS_SCALE`]: the rounded centre of the extent, where the i32 coordinates reach ±2147 km
/// at 1 mm. An extent too large for that is refused.
pub(crate) fn las_offsets(path: &Path, extent: &Extent) -> Result<[f64; 3]> {
    let [lo, hi] = extent;
    // An empty cloud's extent is empty (lo > hi): offsets zero.
    let offsets: [f64; 3] = std::array::from_fn(|k| {
        if lo[k] > hi[k] {
            0.0
        } else {
            (0.5 * (lo[k] + hi[k])).round()
        }
    });
    let limit = i32::MAX as f64 * LAS_SCALE;
    // p - offset rounds monotonically in p, so the farthest point from an offset is at an end
    // of the extent.
    if (0..3).any(|k| {
        lo[k] <= hi[k]
            && ((hi[k] - offsets[k]).abs() >= limit || (lo[k] - offsets[k]).abs() >= limit)
    }) {
        return Err(IoError::format(
            path,
            "cloud extent too large for LAS at 1 mm resolution (over 4000 km)",
        ));
    }
    Ok(offsets)
}

/// The bytes of point records of format 0 (no colours) or 2 (colours): coordinates as
/// integers of [`LAS_SCALE`] about `offsets` (rounded, as the `las` crate's transform does),
/// 8-bit colours spread over the 16-bit range, every other field zero. Written directly: going
/// through `las::Point` per point cost more than the conversion to UTM.
fn las_records(
    points: &[[f64; 3]],
    colors: Option<&[[u8; 3]]>,
    offsets: &[f64; 3],
    out: &mut [u8],
) {
    let len = record_len(colors.is_some());
    for (i, (record, p)) in out.chunks_exact_mut(len).zip(points).enumerate() {
        for k in 0..3 {
            // In range: `las_offsets` refused extents an i32 cannot hold.
            let q = scaled(p[k], offsets[k]) as i32;
            record[4 * k..4 * k + 4].copy_from_slice(&q.to_le_bytes());
        }
        // Intensity, the two flag bytes, scan angle, user data, point source: zero.
        record[12..20].fill(0);
        if let Some(c) = colors {
            for (k, &v) in c[i].iter().enumerate() {
                record[20 + 2 * k..22 + 2 * k].copy_from_slice(&(u16::from(v) * 257).to_le_bytes());
            }
        }
    }
}

/// Bytes of a format 0 (20) or format 2 (26: with RGB) point record.
fn record_len(with_colors: bool) -> usize {
    if with_colors {
        26
    } else {
        20
    }
}

/// The one LAS/LAZ writer behind [`write_las`] and [`write_las_utm`]: 1 mm scale, offset at
/// the rounded centre of the extent, optional colours, and when `wkt` is given an OGC
/// coordinate system WKT VLR with the global-encoding WKT bit set.
fn write_las_with_crs(
    path: &Path,
    points: &[[f64; 3]],
    colors: Option<&[[u8; 3]]>,
    wkt: Option<&str>,
) -> Result<()> {
    write_las_in_slabs(path, points, colors, wkt, LAZ_SLAB)
}

/// [`write_las_with_crs`] handing the writer `slab_points` points at a time (a multiple of the LAZ
/// chunk; the file does not depend on it).
fn write_las_in_slabs(
    path: &Path,
    points: &[[f64; 3]],
    colors: Option<&[[u8; 3]]>,
    wkt: Option<&str>,
    slab_points: usize,
) -> Result<()> {
    let extent = refuse_unstorable(path, points, colors)?;
    let mut builder = las::Builder::from((1, 4));
    builder.point_format = las::point::Format::new(if colors.is_some() { 2 } else { 0 })
        .map_err(|e| las_err(path, e))?;
    if let Some(wkt) = wkt {
        // LAS 1.4: the WKT record is a NUL-terminated string; the WKT bit tells readers to look
        // for it rather than for GeoTIFF keys.
        let mut data = wkt.as_bytes().to_vec();
        data.push(0);
        builder.vlrs.push(las::Vlr {
            user_id: "LASF_Projection".to_string(),
            record_id: 2112,
            description: "OGC coordinate system WKT".to_string(),
            data,
        });
        builder.has_wkt_crs = true;
    }
    let offsets = las_offsets(path, &extent)?;
    let transform = |offset: f64| las::Transform {
        scale: LAS_SCALE,
        offset,
    };
    builder.transforms = las::Vector {
        x: transform(offsets[0]),
        y: transform(offsets[1]),
        z: transform(offsets[2]),
    };
    let header = builder.into_header().map_err(|e| las_err(path, e))?;
    // The las writer finalises the file when dropped and panics if that fails; keep it out of
    // drop so a failure stays an error (on failure the half-written writer is leaked).
    let mut writer = std::mem::ManuallyDrop::new(
        las::Writer::from_path(path, header).map_err(|e| las_err(path, e))?,
    );
    // Slabs of whole LAZ chunks, encoded in parallel and handed to the compressor at once: it
    // compresses a slab's chunks in parallel (point by point, it had one chunk at a time).
    // One buffer for every slab (each fully overwrites it): a fresh 40 MB buffer per slab was
    // mapped and zeroed by the kernel again every time.
    let mut data = las::PointDataBuilder::new()
        .for_header(writer.header())
        .build();
    let len = record_len(colors.is_some());
    for (s, slab) in points.chunks(slab_points).enumerate() {
        data.resize_for(slab.len())
            .par_chunks_mut(LAZ_CHUNK_POINTS * len)
            .zip(slab.par_chunks(LAZ_CHUNK_POINTS))
            .enumerate()
            .for_each(|(c, (out, part))| {
                let first = s * slab_points + c * LAZ_CHUNK_POINTS;
                let colors = colors.map(|all| &all[first..first + part.len()]);
                las_records(part, colors, &offsets, out);
            });
        writer.write_points(&data).map_err(|e| las_err(path, e))?;
    }
    writer.close().map_err(|e| las_err(path, e))?;
    // Closed: dropping it now does nothing more.
    drop(std::mem::ManuallyDrop::into_inner(writer));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use geoff3d_core::utm::to_utm_in_zone;
    use geoff3d_core::{EnuFrame, Vec3};

    #[test]
    fn round_trip_las_and_laz_to_the_millimetre() {
        let dir = tempfile::tempdir().unwrap();
        let cloud = PointCloud {
            points: vec![
                [396_512.123, 5_001_234.567, 250.5],
                [396_600.0, 5_001_300.25, 249.001],
                [396_500.0, 5_001_200.0, 240.0],
            ],
            colors: Some(vec![[0, 128, 255], [1, 2, 3], [9, 9, 9]]),
            ..Default::default()
        };
        for name in ["a.las", "a.laz"] {
            let path = dir.path().join(name);
            write_las(&path, &cloud).unwrap();
            let back = read_las(&path).unwrap();
            assert_eq!(back.colors, cloud.colors);
            for (a, b) in back.points.iter().zip(&cloud.points) {
                for k in 0..3 {
                    assert!(
                        (a[k] - b[k]).abs() <= 0.5e-3 + 1e-9,
                        "{name}: {a:?} vs {b:?}"
                    );
                }
            }
        }
        let plain = dir.path().join("a.las");
        let packed = dir.path().join("a.laz");
        // The .laz file really is compressed (LASzip VLR present, different bytes).
        assert_ne!(
            std::fs::read(&plain).unwrap(),
            std::fs::read(&packed).unwrap()
        );
    }

    #[test]
    fn errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("junk.las");
        std::fs::write(&path, b"not a las file at all").unwrap();
        assert!(read_las(&path)
            .unwrap_err()
            .to_string()
            .contains("junk.las"));
        let nan = PointCloud::from_points(vec![[f64::NAN, 0.0, 0.0]]);
        assert!(write_las(&dir.path().join("n.las"), &nan).is_err());
        let huge = PointCloud::from_points(vec![[0.0, 0.0, 0.0], [1e7, 0.0, 0.0]]);
        assert!(write_las(&dir.path().join("h.las"), &huge)
            .unwrap_err()
            .to_string()
            .contains("too large"));
    }

    /// A LAS 1.4 file from the writer with header fields overwritten: `(offset, bytes)`.
    fn patched_las(dir: &Path, name: &str, patches: &[(usize, &[u8])]) -> std::path::PathBuf {
        let path = dir.join(name);
        let cloud = PointCloud::from_points(vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        write_las(&path, &cloud).unwrap();
        let mut bytes = std::fs::read(&path).unwrap();
        for (at, patch) in patches {
            if bytes.len() < at + patch.len() {
                bytes.resize(at + patch.len(), 0);
            }
            bytes[*at..at + patch.len()].copy_from_slice(patch);
        }
        std::fs::write(&path, bytes).unwrap();
        path
    }

    /// Byte offsets in the LAS 1.4 header.
    const OFFSET_TO_POINTS: usize = 96;
    const LEGACY_POINT_COUNT: usize = 107;
    const FIRST_EVLR_START: usize = 235;
    const EVLR_COUNT: usize = 243;
    const POINT_COUNT_64: usize = 247;

    /// Headers that lie about sizes: the `las` crate multiplied an absurd point count
    /// unchecked (a panic) and allocated an extended VLR as long as claimed, and `laz` its
    /// chunk table (aborts).
    #[test]
    fn headers_that_lie_about_sizes_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let dir = dir.path();
        let many = patched_las(
            dir,
            "many.las",
            &[(LEGACY_POINT_COUNT, &u32::MAX.to_le_bytes())],
        );
        let overflow = patched_las(
            dir,
            "overflow.las",
            &[
                (LEGACY_POINT_COUNT, &0u32.to_le_bytes()),
                (POINT_COUNT_64, &u64::MAX.to_le_bytes()),
            ],
        );
        let file_len = std::fs::metadata(&many).unwrap().len() as usize;
        let mut evlr_header = vec![0u8; EVLR_HEADER_LEN as usize];
        evlr_header[EVLR_LENGTH_AT as usize..][..8].copy_from_slice(&u64::MAX.to_le_bytes());
        let evlr = patched_las(
            dir,
            "evlr.las",
            &[
                (FIRST_EVLR_START, &(file_len as u64).to_le_bytes()),
                (EVLR_COUNT, &1u32.to_le_bytes()),
                (file_len, &evlr_header),
            ],
        );
        // A LAZ chunk table that claims u32::MAX chunks (laz reserved 16 bytes for each).
        let chunks = patched_las(dir, "chunks.laz", &[]);
        let mut bytes = std::fs::read(&chunks).unwrap();
        let data_start = u32::from_le_bytes(bytes[OFFSET_TO_POINTS..][..4].try_into().unwrap());
        let table = u64::from_le_bytes(bytes[data_start as usize..][..8].try_into().unwrap());
        bytes[table as usize + 4..][..4].copy_from_slice(&u32::MAX.to_le_bytes());
        std::fs::write(&chunks, bytes).unwrap();
        for (path, says) in [
            (many, "the file has"),
            (overflow, "the header claims"),
            (evlr, "extended VLR"),
            (chunks, "chunk table claims 4294967295 chunks"),
        ] {
            let err = read_las(&path).unwrap_err().to_string();
            assert!(
                err.contains(path.to_str().unwrap()) && err.contains(says),
                "{err}"
            );
        }
    }

    /// Found by `geoff3d bench fuzz` (target `laz`): a LASzip VLR that lists no items makes
    /// the laz decoder panic ("There should be at least one LazItem"); the panic is contained
    /// and the file refused.
    #[test]
    fn a_laz_decoder_panic_is_a_refused_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = patched_las(dir.path(), "items.laz", &[]);
        let mut bytes = std::fs::read(&path).unwrap();
        let user_id = bytes
            .windows(14)
            .position(|w| w == b"laszip encoded")
            .unwrap();
        // VLR header: reserved (2), user id (16), record id, length, description (54 in all);
        // the item count is the u16 at byte 32 of the LASzip record.
        let item_count = user_id - 2 + 54 + 32;
        bytes[item_count..item_count + 2].copy_from_slice(&0u16.to_le_bytes());
        std::fs::write(&path, bytes).unwrap();
        let err = read_las(&path).unwrap_err().to_string();
        assert!(
            err.contains("items.laz") && err.contains("the reader panicked"),
            "{err}"
        );
    }

    #[test]
    fn clouds_larger_than_a_batch_are_read_whole() {
        let dir = tempfile::tempdir().unwrap();
        let n = READ_BATCH as usize * 2 + 7;
        let cloud = PointCloud::from_points((0..n).map(|i| [i as f64 * 1e-3, 0.0, 1.0]).collect());
        for name in ["big.las", "big.laz"] {
            let path = dir.path().join(name);
            write_las(&path, &cloud).unwrap();
            let back = read_las(&path).unwrap();
            assert_eq!(back.len(), n, "{name}");
            assert!((back.points[n - 1][0] - cloud.points[n - 1][0]).abs() < 1e-6);
        }
    }

    fn wkt_of(path: &Path) -> Option<String> {
        let reader = las::Reader::from_path(path).unwrap();
        let header = reader.header();
        assert!(header.has_wkt_crs(), "global encoding WKT bit");
        let vlr = header.all_vlrs().find(|v| v.is_wkt_crs())?;
        assert_eq!(vlr.user_id, "LASF_Projection");
        assert_eq!(vlr.record_id, 2112);
        assert_eq!(vlr.data.last(), Some(&0), "WKT is NUL-terminated");
        Some(String::from_utf8(vlr.data[..vlr.data.len() - 1].to_vec()).unwrap())
    }

    #[test]
    fn utm_export_round_trips_with_wkt() {
        let dir = tempfile::tempdir().unwrap();
        let origin = Geodetic::new(45.03, 7.62, 349.5);
        let local = PointCloud {
            points: vec![
                [0.0, 0.0, 0.0],
                [123.456, -78.9, 12.3],
                [-950.0, 1200.0, -40.0],
                [2500.0, 2500.0, 150.0],
            ],
            colors: Some(vec![[10, 20, 30], [0, 0, 0], [255, 255, 255], [1, 2, 3]]),
            ..Default::default()
        };
        let frame = EnuFrame::new(origin);
        for name in ["u.las", "u.laz"] {
            let path = dir.path().join(name);
            let zone = write_las_utm(&path, &local, origin).unwrap();
            assert_eq!(zone.epsg(), 32632);
            let back = read_las(&path).unwrap();
            assert_eq!(back.colors, local.colors);
            for (b, p) in back.points.iter().zip(&local.points) {
                let g = frame.enu_to_geodetic(&Vec3::new(p[0], p[1], p[2]));
                let u = to_utm_in_zone(&g, zone);
                let want = [u.easting, u.northing, g.h];
                for k in 0..3 {
                    assert!(
                        (b[k] - want[k]).abs() <= 1.5e-3,
                        "{name}: {b:?} vs {want:?}"
                    );
                }
            }
            // The origin itself lands on its own UTM position at its ellipsoidal height.
            let u0 = geoff3d_core::utm::to_utm(&origin);
            assert!((back.points[0][0] - u0.easting).abs() <= 1e-3);
            assert!((back.points[0][1] - u0.northing).abs() <= 1e-3);
            assert!((back.points[0][2] - 349.5).abs() <= 1e-3);
            let wkt = wkt_of(&path).expect("WKT VLR present");
            assert_eq!(wkt, zone.wkt());
            assert!(wkt.contains("UTM zone 32N") && wkt.contains("\"EPSG\",\"32632\""));
        }
    }

    #[test]
    fn extent_and_finiteness_are_found_across_parallel_parts() {
        let path = Path::new("cloud.laz");
        let n = 3 * EXTENT_CHUNK + 17;
        let mut points: Vec<[f64; 3]> = (0..n)
            .map(|i| {
                let f = i as f64;
                [(f * 0.37).sin() * 50.0, f * 0.25 - 9.0, (f * 0.11).cos()]
            })
            .collect();
        let serial = points
            .iter()
            .fold([[f64::INFINITY; 3], [f64::NEG_INFINITY; 3]], |e, p| {
                [
                    std::array::from_fn(|k| e[0][k].min(p[k])),
                    std::array::from_fn(|k| e[1][k].max(p[k])),
                ]
            });
        assert_eq!(refuse_unstorable(path, &points, None).unwrap(), serial);
        let offsets = las_offsets(path, &serial).unwrap();
        assert_eq!(
            offsets,
            std::array::from_fn(|k| (0.5 * (serial[0][k] + serial[1][k])).round())
        );
        // A non-finite coordinate in the last part only.
        points[n - 2][1] = f64::INFINITY;
        let err = refuse_unstorable(path, &points, None)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("non-finite") && err.contains("cloud.laz"),
            "{err}"
        );
        // Beyond ±2147 km of the centre at 1 mm, on either end of an axis.
        for far in [[0.0, -5.0e6, 0.0], [0.0, 0.0, 4.4e6]] {
            let far: [f64; 3] = far;
            let e = [[-1.0, far[1].min(-1.0), -1.0], [1.0, 1.0, far[2].max(1.0)]];
            assert!(las_offsets(path, &e)
                .unwrap_err()
                .to_string()
                .contains("too large"));
        }
        assert_eq!(
            las_offsets(path, &refuse_unstorable(path, &[], None).unwrap()).unwrap(),
            [0.0; 3]
        );
    }

    #[test]
    fn plain_export_has_no_crs() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.las");
        write_las(&path, &PointCloud::from_points(vec![[1.0, 2.0, 3.0]])).unwrap();
        let reader = las::Reader::from_path(&path).unwrap();
        assert!(reader.header().get_wkt_crs_bytes().is_none());
        assert!(!reader.header().has_wkt_crs());
    }

    #[test]
    fn utm_export_refuses_bad_input() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.las");
        let ok = PointCloud::from_points(vec![[0.0, 0.0, 0.0]]);
        let bad_origin = Geodetic::new(f64::NAN, 7.62, 0.0);
        assert!(write_las_utm(&path, &ok, bad_origin).is_err());
        let origin = Geodetic::new(45.03, 7.62, 349.5);
        let nan = PointCloud::from_points(vec![[0.0, f64::NAN, 0.0]]);
        assert!(write_las_utm(&path, &nan, origin)
            .unwrap_err()
            .to_string()
            .contains("non-finite"));
        let mismatched = PointCloud {
            colors: Some(vec![]),
            ..ok
        };
        assert!(write_las_utm(&path, &mismatched, origin).is_err());
    }

    #[test]
    fn records_are_the_las_crates_bytes() {
        // The las crate's own point encoding is the oracle, with and without colours, on
        // coordinates either side of the offsets.
        let offsets = [396_000.0, 5_001_000.0, 240.0];
        let points: Vec<[f64; 3]> = (0..2_000)
            .map(|i| {
                let f = i as f64;
                [
                    offsets[0] + (f * 0.3711).sin() * 900.0,
                    offsets[1] - f * 0.0005,
                    offsets[2] + (f * 0.7).cos() * 30.0 - 0.0015 * (i % 3) as f64,
                ]
            })
            .collect();
        let colors: Vec<[u8; 3]> = (0..points.len())
            .map(|i| [i as u8, 255 - (i / 8) as u8, (i % 2) as u8 * 255])
            .collect();
        let transforms = las::Vector {
            x: las::Transform {
                scale: LAS_SCALE,
                offset: offsets[0],
            },
            y: las::Transform {
                scale: LAS_SCALE,
                offset: offsets[1],
            },
            z: las::Transform {
                scale: LAS_SCALE,
                offset: offsets[2],
            },
        };
        for with_colors in [false, true] {
            let format = las::point::Format::new(if with_colors { 2 } else { 0 }).unwrap();
            let c = with_colors.then_some(&colors[..]);
            let mut expected = Vec::new();
            for (i, p) in points.iter().enumerate() {
                let point = las::Point {
                    x: p[0],
                    y: p[1],
                    z: p[2],
                    color: c.map(|c| las::Color {
                        red: c[i][0] as u16 * 257,
                        green: c[i][1] as u16 * 257,
                        blue: c[i][2] as u16 * 257,
                    }),
                    ..Default::default()
                };
                let raw = point.into_raw(&transforms).unwrap();
                raw.write_to(&mut expected, &format).unwrap();
            }
            let mut ours = vec![0xAA; points.len() * record_len(with_colors)];
            las_records(&points, c, &offsets, &mut ours);
            assert_eq!(ours, expected, "colours {with_colors}");
        }
    }

    #[test]
    fn laz_written_in_slabs_of_chunks_is_the_same_file() {
        let dir = tempfile::tempdir().unwrap();
        // Three LAZ chunks, the last one short.
        let n = 2 * LAZ_CHUNK_POINTS + 3_001;
        let points: Vec<[f64; 3]> = (0..n)
            .map(|i| {
                let f = i as f64;
                [
                    396_000.0 + (f * 0.37) % 900.0,
                    5_001_000.0 + f * 0.011,
                    240.0 + (f * 0.7).sin(),
                ]
            })
            .collect();
        let colors: Vec<[u8; 3]> = (0..n)
            .map(|i| [i as u8, (i / 256) as u8, (i % 7) as u8])
            .collect();
        let write = |name: &str, slab: usize| {
            let path = dir.path().join(name);
            write_las_in_slabs(&path, &points, Some(&colors), Some("WKT"), slab).unwrap();
            std::fs::read(path).unwrap()
        };
        let one = write("one.laz", LAZ_SLAB);
        assert_eq!(
            one,
            write("two.laz", 2 * LAZ_CHUNK_POINTS),
            "slab size changed the file"
        );
        let back = read_las(&dir.path().join("one.laz")).unwrap();
        assert_eq!(back.colors.as_deref(), Some(&colors[..]));
        for (b, p) in back.points.iter().zip(&points) {
            assert!(
                (0..3).all(|k| (b[k] - p[k]).abs() <= 0.5e-3 + 1e-9),
                "{b:?} {p:?}"
            );
        }
    }

    #[test]
    fn parallel_conversion_keeps_order_across_chunks() {
        // More than one chunk, so the zip of parallel chunks is exercised.
        let origin = Geodetic::new(-33.9, 151.2, 40.0);
        let zone = UtmZone::for_position(origin.lat, origin.lon);
        let n = 2 * UTM_CHUNK + 7;
        let points: Vec<[f64; 3]> = (0..n)
            .map(|i| [i as f64 * 0.1, -(i as f64) * 0.05, 1.0])
            .collect();
        let utm = enu_to_utm(&points, origin, zone, &[points.len()]);
        let exact = EnuToUtm::new(origin, zone);
        for i in [0, UTM_CHUNK - 1, UTM_CHUNK, n - 1] {
            let e = exact.exact(&points[i]);
            // Interpolated within nanometres of the exact conversion (core::enu_utm).
            assert!((0..3).all(|k| (utm[i][k] - e[k]).abs() < 2e-8), "{i}");
        }
        assert!(!zone.north && zone.number == 56);
    }

    #[test]
    fn segments_converted_apart_match_the_whole() {
        let origin = Geodetic::new(45.03, 7.62, 300.0);
        let zone = UtmZone::for_position(origin.lat, origin.lon);
        let segments = [UTM_CHUNK + 5, 3, 2 * UTM_CHUNK];
        let n: usize = segments.iter().sum();
        let points: Vec<[f64; 3]> = (0..n)
            .map(|i| [(i % 977) as f64 * 0.3, i as f64 * 0.01, (i % 13) as f64])
            .collect();
        let whole = enu_to_utm(&points, origin, zone, &segments);
        let mut apart = Vec::new();
        let mut start = 0;
        for len in segments {
            apart.extend(enu_to_utm(
                &points[start..start + len],
                origin,
                zone,
                &[len],
            ));
            start += len;
        }
        assert_eq!(whole, apart);
        // Points beyond the segments are converted as one more.
        let short = enu_to_utm(&points, origin, zone, &segments[..2]);
        let tail = enu_to_utm(&points[UTM_CHUNK + 8..], origin, zone, &[]);
        assert_eq!(short[UTM_CHUNK + 8..], tail[..]);
        assert_eq!(short[..UTM_CHUNK + 8], whole[..UTM_CHUNK + 8]);
    }
}
