//! LAS and LAZ point clouds (ASPRS LAS 1.4, LAZ compression chosen by the `.laz` extension),
//! through the `las` crate. Coordinates and RGB colours are read and written; the other LAS
//! fields (intensity, classification, returns) are not used by geoff3d.

use crate::error::{IoError, Result};
use crate::ply::PointCloud;
use std::path::Path;

/// Coordinates are stored as integers times this scale (LAS convention): 1 mm.
const LAS_SCALE: f64 = 0.001;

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
/// the offset at the minimum corner, so large georeferenced coordinates keep their precision.
/// Point format 2 (with colour) when the cloud has colours, else 0.
pub fn write_las(path: &Path, cloud: &PointCloud) -> Result<()> {
    cloud
        .check_lengths()
        .map_err(|m| IoError::format(path, m))?;
    if cloud.count_non_finite() > 0 {
        return Err(IoError::format(
            path,
            "LAS cannot store non-finite coordinates",
        ));
    }
    let mut builder = las::Builder::from((1, 4));
    builder.point_format = las::point::Format::new(if cloud.colors.is_some() { 2 } else { 0 })
        .map_err(|e| las_err(path, e))?;
    // Offset at the centre of the extent: the i32 coordinates then reach ±2147 km at 1 mm.
    let offset = |axis: usize| -> f64 {
        let (lo, hi) = cloud
            .points
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p[axis]), hi.max(p[axis]))
            });
        if cloud.is_empty() {
            0.0
        } else {
            (0.5 * (lo + hi)).round()
        }
    };
    let offsets = [offset(0), offset(1), offset(2)];
    let limit = i32::MAX as f64 * LAS_SCALE;
    if cloud
        .points
        .iter()
        .any(|p| (0..3).any(|k| (p[k] - offsets[k]).abs() >= limit))
    {
        return Err(IoError::format(
            path,
            "cloud extent too large for LAS at 1 mm resolution (over 4000 km)",
        ));
    }
    builder.transforms = las::Vector {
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
    let header = builder.into_header().map_err(|e| las_err(path, e))?;
    // The las writer finalises the file when dropped and panics if that fails; keep it out of
    // drop so a failure stays an error (on failure the half-written writer is leaked).
    let mut writer = std::mem::ManuallyDrop::new(
        las::Writer::from_path(path, header).map_err(|e| las_err(path, e))?,
    );
    for (i, p) in cloud.points.iter().enumerate() {
        let color = cloud.colors.as_ref().map(|c| {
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
}
