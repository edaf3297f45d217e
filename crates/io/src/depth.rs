//! Depth maps on disk: `.npy` or `.exr` z-depth in metres. Values outside (1e-6, 1e6) or
//! non-finite mean "no depth" and are stored as 0.

use crate::error::{IoError, Result};
use crate::npy::read_npy;
use geoff3d_core::predictor::Map2;
use std::path::Path;

/// Valid depth lies strictly inside this interval (metres), as in the reference benchmarks.
pub const DEPTH_MIN: f32 = 1e-6;
pub const DEPTH_MAX: f32 = 1e6;

/// Read a depth map (`.npy` or `.exr`), invalid samples set to 0.
pub fn read_depth(path: &Path) -> Result<Map2> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let mut map = match ext.as_deref() {
        Some("npy") => read_npy(path)?,
        Some("exr") => read_exr(path)?,
        _ => {
            return Err(IoError::format(
                path,
                "unknown depth format (expected .npy or .exr)",
            ))
        }
    };
    for v in &mut map.data {
        if !(v.is_finite() && *v > DEPTH_MIN && *v < DEPTH_MAX) {
            *v = 0.0;
        }
    }
    Ok(map)
}

/// Read the depth channel of an EXR file: the first of Y, Z, R, depth, Depth that exists,
/// else the first channel.
fn read_exr(path: &Path) -> Result<Map2> {
    let image = exr::prelude::read_first_flat_layer_from_file(path)
        .map_err(|e| IoError::format(path, format!("cannot read EXR: {e}")))?;
    let layer = &image.layer_data;
    let channels = &layer.channel_data.list;
    if channels.is_empty() {
        return Err(IoError::format(path, "EXR has no channels"));
    }
    let pick = ["Y", "Z", "R", "depth", "Depth"]
        .iter()
        .find_map(|want| channels.iter().position(|c| c.name.to_string() == *want))
        .unwrap_or(0);
    let data: Vec<f32> = channels[pick].sample_data.values_as_f32().collect();
    let (w, h) = (layer.size.width(), layer.size.height());
    if data.len() != w * h {
        return Err(IoError::format(
            path,
            "EXR channel size does not match the layer size",
        ));
    }
    Ok(Map2 {
        width: w as u32,
        height: h as u32,
        data,
    })
}

/// Nearest-neighbour resize of a depth map (depth must never be interpolated across edges).
/// Sample positions are pixel centres.
pub fn resize_nearest(map: &Map2, width: u32, height: u32) -> Map2 {
    if map.width == width && map.height == height {
        return map.clone();
    }
    let sx = map.width as f64 / width as f64;
    let sy = map.height as f64 / height as f64;
    let mut out = Vec::with_capacity(width as usize * height as usize);
    for v in 0..height {
        let src_v = (((v as f64 + 0.5) * sy).floor() as u32).min(map.height - 1);
        for u in 0..width {
            let src_u = (((u as f64 + 0.5) * sx).floor() as u32).min(map.width - 1);
            out.push(map.get(src_u, src_v));
        }
    }
    Map2 {
        width,
        height,
        data: out,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::npy::write_npy;

    #[test]
    fn invalid_values_become_zero() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.npy");
        write_npy(
            &p,
            &Map2 {
                width: 4,
                height: 1,
                data: vec![5.0, f32::NAN, -1.0, 2e6],
            },
        )
        .unwrap();
        assert_eq!(read_depth(&p).unwrap().data, vec![5.0, 0.0, 0.0, 0.0]);
        assert!(read_depth(&dir.path().join("d.tif")).is_err());
    }

    #[test]
    fn nearest_resize_picks_centres() {
        let m = Map2 {
            width: 4,
            height: 2,
            data: (0..8).map(|x| x as f32).collect(),
        };
        let r = resize_nearest(&m, 2, 1);
        // Output pixel centres (0.5, 0.5) and (1.5, 0.5) map to source (1, 1) and (3, 1).
        assert_eq!(r.data, vec![5.0, 7.0]);
    }
}
