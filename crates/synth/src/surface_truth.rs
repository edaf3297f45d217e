//! Maps scored against a simulated scene. A DSM against the exact surface: at every cell centre the height of
//! the top surface (ray cast straight down), as an ellipsoidal height like the map's. Only the
//! cells whose exact surface point falls inside at least one camera's image count (the
//! survey's footprint; occlusion is ignored, so a wall's foot can count as seen). An
//! orthophoto against an orthographic render: every cell's colour straight from above, shaded
//! as the camera renders are (the shading does not depend on the viewpoint), by PSNR.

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
    let zone = UtmZone::from_epsg(grid.epsg).expect("a UTM map");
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

/// The exact orthophoto of a grid: per cell centre, the colour of the top surface seen
/// straight down (8-bit, as the renders), `None` where nothing is hit.
pub fn orthographic_render(
    world: &World,
    origin: Geodetic,
    grid: &GeoGrid,
    width: usize,
    height: usize,
) -> Vec<Option<[u8; 3]>> {
    let frame = EnuFrame::new(origin);
    let zone = UtmZone::from_epsg(grid.epsg).expect("a UTM map");
    let light = crate::render::Lighting::default();
    let top = world.z_range()[1] + 1.0;
    let down = Vec3::new(0.0, 0.0, -1.0);
    (0..width * height)
        .into_par_iter()
        .map(|i| {
            let utm = Utm {
                zone,
                easting: grid.west + ((i % width) as f64 + 0.5) * grid.cell,
                northing: grid.north - ((i / width) as f64 + 0.5) * grid.cell,
            };
            let local = frame.geodetic_to_enu(&from_utm(&utm, origin.h));
            let o = Vec3::new(local.x, local.y, top);
            let hit = world.intersect(&o, &down)?;
            let c = crate::render::shade(world, &light, &hit, &(o + down * hit.t), &down);
            Some(c.map(crate::render::to_u8))
        })
        .collect()
}

/// PSNR (dB, peak 255) of an RGBA orthophoto against an orthographic render, over the cells
/// both have (alpha > 0 and a surface hit), with the fraction of render cells covered.
pub fn ortho_psnr(ortho: &[[u8; 4]], truth: &[Option<[u8; 3]>]) -> (f64, f64) {
    let (mut se, mut n, mut hits) = (0f64, 0usize, 0usize);
    for (o, t) in ortho.iter().zip(truth) {
        let Some(t) = t else { continue };
        hits += 1;
        if o[3] == 0 {
            continue;
        }
        for c in 0..3 {
            let d = o[c] as f64 - t[c] as f64;
            se += d * d;
        }
        n += 3;
    }
    let mse = se / n.max(1) as f64;
    (
        10.0 * (255.0 * 255.0 / mse).log10(),
        n as f64 / 3.0 / hits.max(1) as f64,
    )
}

/// A DSM GeoTIFF (Float32 with nodata) read back and scored by [`dsm_accuracy`]; with its grid.
pub fn dsm_file_accuracy(
    world: &World,
    origin: Geodetic,
    cameras: &[(Se3, Pinhole)],
    path: &std::path::Path,
) -> Result<(GeoGrid, DsmAccuracy), crate::SynthError> {
    let (grid, raster) = geoff3d_io::cog::read_geotiff(path)?;
    let geoff3d_io::cog::Pixels::Float32 { values, nodata } = raster.pixels else {
        return Err(geoff3d_io::IoError::format(path, "not a Float32 DSM").into());
    };
    let acc = dsm_accuracy(world, origin, cameras, &grid, &values, raster.width, nodata);
    Ok((grid, acc))
}

/// An orthophoto GeoTIFF (RGBA) read back and scored by [`ortho_psnr`] against the
/// [`orthographic_render`] on its grid: its grid, the PSNR (dB) and the render's cells covered.
pub fn ortho_file_psnr(
    world: &World,
    origin: Geodetic,
    path: &std::path::Path,
) -> Result<(GeoGrid, f64, f64), crate::SynthError> {
    let (grid, raster) = geoff3d_io::cog::read_geotiff(path)?;
    let geoff3d_io::cog::Pixels::Rgba8 { pixels } = raster.pixels else {
        return Err(geoff3d_io::IoError::format(path, "not an RGBA orthophoto").into());
    };
    let render = orthographic_render(world, origin, &grid, raster.width, raster.height);
    let (psnr, covered) = ortho_psnr(&pixels, &render);
    Ok((grid, psnr, covered))
}
