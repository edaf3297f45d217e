//! LAS and LAZ point clouds (ASPRS LAS 1.4, LAZ compression chosen by the `.laz` extension),
//! through the `las` crate. Coordinates and RGB colours are read and written; the other LAS
//! fields (intensity, classification, returns) are not used by geoff3d.
//!
//! Two writers share one core: [`write_las`] stores coordinates as they are (no CRS), and
//! [`write_las_utm`] converts a local ENU cloud to UTM and records the zone as an OGC WKT VLR,
//! so GIS tools place the cloud on the map without a side-car file.

use crate::error::{IoError, Result};
use crate::ply::PointCloud;
use geoff3d_core::utm::{to_utm_in_zone, UtmZone};
use geoff3d_core::{EnuFrame, Geodetic, Vec3};
use rayon::prelude::*;
use std::path::Path;

/// Coordinates are stored as integers times this scale (LAS convention): 1 mm.
const LAS_SCALE: f64 = 0.001;

/// Points converted per rayon task in [`write_las_utm`]: large enough to amortise scheduling,
/// small enough to balance a 10M-point cloud over all cores.
const UTM_CHUNK: usize = 16 * 1024;

fn las_err(path: &Path, e: las::Error) -> IoError {
    IoError::format(path, format!("LAS/LAZ: {e}"))
}

/// Read a `.las` or `.laz` file. Colours (16-bit in LAS) are scaled to 8 bits.
pub fn read_las(path: &Path) -> Result<PointCloud> {
    let mut reader = las::Reader::from_path(path).map_err(|e| las_err(path, e))?;
    let has_color = reader.header().point_format().has_color;
    let data = reader.read_all().map_err(|e| las_err(path, e))?;
    let mut points = Vec::with_capacity(data.len());
    let mut colors = has_color.then(|| Vec::with_capacity(data.len()));
    for point in data.points() {
        let point = point.map_err(|e| las_err(path, e))?;
        points.push([point.x, point.y, point.z]);
        if let Some(colors) = colors.as_mut() {
            let c = point.color.unwrap_or_default();
            // 16-bit channel to 8 bits, rounding (65535 ↦ 255).
            let to8 = |v: u16| ((v as u32 + 128) / 257).min(255) as u8;
            colors.push([to8(c.red), to8(c.green), to8(c.blue)]);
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
    let utm = enu_to_utm(&cloud_local.points, origin, zone);
    write_las_with_crs(path, &utm, cloud_local.colors.as_deref(), Some(&zone.wkt()))?;
    Ok(zone)
}

/// Local ENU about `origin` to (easting, northing, ellipsoidal height) in `zone`, in parallel.
fn enu_to_utm(points: &[[f64; 3]], origin: Geodetic, zone: UtmZone) -> Vec<[f64; 3]> {
    let frame = EnuFrame::new(origin);
    let mut out = vec![[0.0; 3]; points.len()];
    out.par_chunks_mut(UTM_CHUNK)
        .zip(points.par_chunks(UTM_CHUNK))
        .for_each(|(out, local)| {
            for (o, p) in out.iter_mut().zip(local) {
                let g = frame.enu_to_geodetic(&Vec3::new(p[0], p[1], p[2]));
                let u = to_utm_in_zone(&g, zone);
                *o = [u.easting, u.northing, g.h];
            }
        });
    out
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
    if let Some(c) = colors {
        if c.len() != points.len() {
            return Err(IoError::format(
                path,
                format!("colors has {} entries for {} points", c.len(), points.len()),
            ));
        }
    }
    if !points.iter().flatten().all(|c| c.is_finite()) {
        return Err(IoError::format(
            path,
            "LAS cannot store non-finite coordinates",
        ));
    }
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
    // Offset at the centre of the extent: the i32 coordinates then reach ±2147 km at 1 mm.
    let offset = |axis: usize| -> f64 {
        let (lo, hi) = points
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p[axis]), hi.max(p[axis]))
            });
        if points.is_empty() {
            0.0
        } else {
            (0.5 * (lo + hi)).round()
        }
    };
    let offsets = [offset(0), offset(1), offset(2)];
    let limit = i32::MAX as f64 * LAS_SCALE;
    if points
        .iter()
        .any(|p| (0..3).any(|k| (p[k] - offsets[k]).abs() >= limit))
    {
        return Err(IoError::format(
            path,
            "cloud extent too large for LAS at 1 mm resolution (over 4000 km)",
        ));
    }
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
    for (i, p) in points.iter().enumerate() {
        let color = colors.map(|c| {
            let [r, g, b] = c[i];
            las::Color {
                red: r as u16 * 257,
                green: g as u16 * 257,
                blue: b as u16 * 257,
            }
        });
        let point = las::Point {
            x: p[0],
            y: p[1],
            z: p[2],
            color,
            ..Default::default()
        };
        writer.write_point(point).map_err(|e| las_err(path, e))?;
    }
    writer.close().map_err(|e| las_err(path, e))?;
    // Closed: dropping it now does nothing more.
    drop(std::mem::ManuallyDrop::into_inner(writer));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn parallel_conversion_keeps_order_across_chunks() {
        // More than one chunk, so the zip of parallel chunks is exercised.
        let origin = Geodetic::new(-33.9, 151.2, 40.0);
        let zone = UtmZone::for_position(origin.lat, origin.lon);
        let n = 2 * UTM_CHUNK + 7;
        let points: Vec<[f64; 3]> = (0..n)
            .map(|i| [i as f64 * 0.1, -(i as f64) * 0.05, 1.0])
            .collect();
        let utm = enu_to_utm(&points, origin, zone);
        let frame = EnuFrame::new(origin);
        for i in [0, UTM_CHUNK - 1, UTM_CHUNK, n - 1] {
            let p = points[i];
            let g = frame.enu_to_geodetic(&Vec3::new(p[0], p[1], p[2]));
            let u = to_utm_in_zone(&g, zone);
            assert_eq!(utm[i], [u.easting, u.northing, g.h]);
        }
        assert!(!zone.north && zone.number == 56);
    }
}
