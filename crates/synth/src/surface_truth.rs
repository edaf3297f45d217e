//! A DSM scored against a simulated scene's exact surface: at every cell centre the height of
//! the top surface (ray cast straight down), as an ellipsoidal height like the map's. Only the
//! cells whose exact surface point falls inside at least one camera's image count (the
//! survey's footprint; occlusion is ignored, so a wall's foot can count as seen).

use crate::world::World;
use geoff3d_core::utm::{from_utm, Utm, UtmZone};
use geoff3d_core::{EnuFrame, Geodetic, Pinhole, Se3, Vec3};
use geoff3d_io::cog::GeoGrid;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// How close a DSM is to the exact surface.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DsmAccuracy {
    /// Cells of the survey's footprint, and those the DSM has a height for.
    pub cells_seen: usize,
    pub cells_valid: usize,
    /// cells_valid / cells_seen.
    pub completeness: f64,
    /// Over the valid cells of the footprint: RMSE, mean (bias), median and 95th percentile
    /// of |error|. The highest point of a cell stands above the surface at its centre on
    /// slopes and at roof edges, so the mean is positive even for an exact cloud.
    pub rmse_m: f64,
    pub mean_error_m: f64,
    pub median_abs_error_m: f64,
    pub p95_abs_error_m: f64,
}

/// Score `values` (row-major on `grid`, `width` wide, `nodata` for empty cells) against the
/// surface of `world`, the scene being local ENU about `origin`, seen by `cameras`.
pub fn dsm_accuracy(
    world: &World,
    origin: Geodetic,
    cameras: &[(Se3, Pinhole)],
    grid: &GeoGrid,
    values: &[f32],
    width: usize,
    nodata: f32,
) -> DsmAccuracy {
    let frame = EnuFrame::new(origin);
    let zone = UtmZone {
        number: (grid.epsg % 100) as u8,
        north: grid.epsg < 32700,
    };
    let world_to_cams: Vec<(Se3, Pinhole)> =
        cameras.iter().map(|(c, k)| (c.inverse(), *k)).collect();
    let seen = |p: &Vec3| {
        world_to_cams.iter().any(|(w2c, k)| {
            k.project(&w2c.apply(p)).is_some_and(|(u, v)| {
                u >= 0.0 && v >= 0.0 && u < k.width as f64 && v < k.height as f64
            })
        })
    };
    // Per cell: None outside the footprint, Some(None) seen but empty, Some(Some(e)) an error.
    let cells: Vec<Option<Option<f64>>> = (0..values.len())
        .into_par_iter()
        .map(|i| {
            let (x, y) = (i % width, i / width);
            let utm = Utm {
                zone,
                easting: grid.west + (x as f64 + 0.5) * grid.cell,
                northing: grid.north - (y as f64 + 0.5) * grid.cell,
            };
            let local = frame.geodetic_to_enu(&from_utm(&utm, origin.h));
            let z = world.surface_height(local.x, local.y)?;
            let exact = Vec3::new(local.x, local.y, z);
            if !seen(&exact) {
                return None;
            }
            let h_exact = frame.enu_to_geodetic(&exact).h;
            Some((values[i] != nodata && values[i].is_finite()).then(|| values[i] as f64 - h_exact))
        })
        .collect();
    let errors: Vec<f64> = cells.iter().flatten().flatten().copied().collect();
    let cells_seen = cells.iter().filter(|c| c.is_some()).count();
    let n = errors.len().max(1) as f64;
    let mut abs: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
    abs.sort_by(f64::total_cmp);
    DsmAccuracy {
        cells_seen,
        cells_valid: errors.len(),
        completeness: errors.len() as f64 / cells_seen.max(1) as f64,
        rmse_m: (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt(),
        mean_error_m: errors.iter().sum::<f64>() / n,
        median_abs_error_m: geoff3d_core::stats::quantile_sorted(&abs, 0.5).unwrap_or(f64::NAN),
        p95_abs_error_m: geoff3d_core::stats::quantile_sorted(&abs, 0.95).unwrap_or(f64::NAN),
    }
}
