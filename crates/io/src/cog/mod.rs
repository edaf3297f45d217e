//! Cloud-Optimized GeoTIFF writer for the run's maps (DSM, orthophoto).
//!
//! The layout is the one GDAL's COG driver writes and its validator checks: the full-resolution
//! directory first, then one directory per overview (each half the size of the one before,
//! down to a single tile), all directories before any pixel data; the pixel data from the
//! smallest overview to the full resolution, tiles in row order. Tiles are 256 × 256,
//! DEFLATE-compressed behind the predictor that suits the samples. The georeference is the
//! GeoTIFF 1.0 model: a projected CRS by EPSG code (the survey's UTM zone), pixel-is-area, one
//! tie point at the north-west corner and the cell size. BigTIFF is chosen only when the file
//! would pass 4 GiB.

mod ifd;
mod overview;
mod read;
mod tiles;

pub use read::{read_geotiff, read_geotiff_preview};

use crate::error::{IoError, Result};
use ifd::Entry;
use std::path::Path;

/// Tile edge in pixels (GDAL's COG default).
pub const TILE: usize = 256;

/// Where a raster lies: a north-up grid in a projected CRS.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeoGrid {
    /// EPSG code of the projected CRS (e.g. 32632, WGS 84 / UTM zone 32N).
    pub epsg: u32,
    /// Easting of the west edge of the first column (metres).
    pub west: f64,
    /// Northing of the north edge of the first row (metres).
    pub north: f64,
    /// Cell size (metres), the same along both axes.
    pub cell: f64,
    /// EPSG code of the vertical CRS of the values, when known (5714: mean sea level height;
    /// 4979: WGS 84 ellipsoidal height, as GDAL reads a geographic 3D code there).
    pub vertical_epsg: Option<u16>,
}

/// A raster's samples, row-major from the north-west corner.
#[derive(Clone, Debug, PartialEq)]
pub enum Pixels {
    /// One Float32 band with a nodata value (recorded in the GDAL_NODATA tag).
    Float32 { values: Vec<f32>, nodata: f32 },
    /// RGB with an alpha band (0 = no data), 8 bits each.
    Rgba8 { pixels: Vec<[u8; 4]> },
}

/// A raster level: its size and samples.
#[derive(Clone, Debug, PartialEq)]
pub struct Raster {
    pub width: usize,
    pub height: usize,
    pub pixels: Pixels,
}

/// What was written.
#[derive(Clone, Debug, PartialEq)]
pub struct CogSummary {
    /// (width, height) of the full resolution and of each overview, largest first.
    pub levels: Vec<(usize, usize)>,
    pub bytes: u64,
    pub bigtiff: bool,
}

// TIFF and GeoTIFF tags used here.
const NEW_SUBFILE_TYPE: u16 = 254;
const IMAGE_WIDTH: u16 = 256;
const IMAGE_LENGTH: u16 = 257;
const BITS_PER_SAMPLE: u16 = 258;
const COMPRESSION: u16 = 259;
const PHOTOMETRIC: u16 = 262;
const SAMPLES_PER_PIXEL: u16 = 277;
const PLANAR_CONFIG: u16 = 284;
const SOFTWARE: u16 = 305;
const PREDICTOR: u16 = 317;
const TILE_WIDTH: u16 = 322;
const TILE_LENGTH: u16 = 323;
const TILE_OFFSETS: u16 = 324;
const TILE_BYTE_COUNTS: u16 = 325;
const EXTRA_SAMPLES: u16 = 338;
const SAMPLE_FORMAT: u16 = 339;
const MODEL_PIXEL_SCALE: u16 = 33550;
const MODEL_TIEPOINT: u16 = 33922;
const GEO_KEY_DIRECTORY: u16 = 34735;
const GDAL_NODATA: u16 = 42113;

/// Write `raster` at `grid` to `path` as a Cloud-Optimized GeoTIFF (atomically).
pub fn write_cog(path: &Path, grid: &GeoGrid, raster: Raster) -> Result<CogSummary> {
    check(path, grid, &raster)?;
    let mut levels = vec![raster];
    while let Some(last) = levels.last() {
        if last.width.max(last.height) <= TILE {
            break;
        }
        let next = overview::halve(last);
        levels.push(next);
    }
    let encoded: Vec<Vec<Vec<u8>>> = levels
        .iter()
        .map(|l| tiles::encode_level(l, TILE))
        .collect();
    let data_bytes: u64 = encoded.iter().flatten().map(|t| t.len() as u64).sum();
    let directories = |big: bool, offsets: &[Vec<u64>]| -> Vec<Vec<Entry>> {
        levels
            .iter()
            .enumerate()
            .map(|(i, l)| directory(l, i, grid, &offsets[i], &encoded[i], big))
            .collect()
    };
    let placeholder: Vec<Vec<u64>> = encoded.iter().map(|t| vec![0; t.len()]).collect();
    let layout_size = |big: bool| -> u64 {
        ifd::header_size(big)
            + directories(big, &placeholder)
                .iter()
                .map(|d| ifd::directory_size(d, big))
                .sum::<u64>()
    };
    let big = layout_size(false) + data_bytes > u32::MAX as u64;
    let data_start = layout_size(big);
    // Pixel data: the smallest overview first, the full resolution last.
    let mut offsets = placeholder.clone();
    let mut at = data_start;
    for i in (0..levels.len()).rev() {
        for (t, tile) in encoded[i].iter().enumerate() {
            offsets[i][t] = at;
            at += tile.len() as u64;
        }
    }
    let dirs = directories(big, &offsets);
    let mut ifd_at = ifd::header_size(big);
    let mut heads = Vec::with_capacity(dirs.len());
    for (i, d) in dirs.iter().enumerate() {
        let size = ifd::directory_size(d, big);
        let next = if i + 1 < dirs.len() { ifd_at + size } else { 0 };
        heads.push(ifd::write_directory(d, big, ifd_at, next));
        ifd_at += size;
    }
    debug_assert_eq!(ifd_at, data_start);
    crate::atomic::write_atomic_with(path, |w| {
        w.write_all(&ifd::header(big, ifd::header_size(big)))?;
        for h in &heads {
            w.write_all(h)?;
        }
        for level in encoded.iter().rev() {
            for tile in level {
                w.write_all(tile)?;
            }
        }
        Ok(())
    })?;
    Ok(CogSummary {
        levels: levels.iter().map(|l| (l.width, l.height)).collect(),
        bytes: at,
        bigtiff: big,
    })
}

fn check(path: &Path, grid: &GeoGrid, raster: &Raster) -> Result<()> {
    let fail = |m: String| Err(IoError::format(path, m));
    if raster.width == 0 || raster.height == 0 {
        return fail(format!(
            "empty raster ({} × {})",
            raster.width, raster.height
        ));
    }
    let n = match &raster.pixels {
        Pixels::Float32 { values, .. } => values.len(),
        Pixels::Rgba8 { pixels } => pixels.len(),
    };
    if n != raster.width * raster.height {
        return fail(format!(
            "{n} samples for a {} × {} raster",
            raster.width, raster.height
        ));
    }
    if !(grid.cell.is_finite()
        && grid.cell > 0.0
        && grid.west.is_finite()
        && grid.north.is_finite())
    {
        return fail(format!("invalid grid {grid:?}"));
    }
    if u16::try_from(grid.epsg).is_err() {
        return fail(format!("EPSG {} does not fit a GeoTIFF 1.0 key", grid.epsg));
    }
    Ok(())
}

/// The directory of level `index` (0 = full resolution, which also carries the georeference).
fn directory(
    level: &Raster,
    index: usize,
    grid: &GeoGrid,
    offsets: &[u64],
    tiles: &[Vec<u8>],
    big: bool,
) -> Vec<Entry> {
    let counts: Vec<u32> = tiles.iter().map(|t| t.len() as u32).collect();
    let (bits, photometric, samples, predictor, format): (&[u16], u16, u16, u16, u16) =
        match &level.pixels {
            Pixels::Float32 { .. } => (&[32], 1, 1, 3, 3),
            Pixels::Rgba8 { .. } => (&[8, 8, 8, 8], 2, 4, 2, 1),
        };
    let mut e = vec![
        Entry::longs(NEW_SUBFILE_TYPE, &[u32::from(index > 0)]),
        Entry::longs(IMAGE_WIDTH, &[level.width as u32]),
        Entry::longs(IMAGE_LENGTH, &[level.height as u32]),
        Entry::shorts(BITS_PER_SAMPLE, bits),
        Entry::shorts(COMPRESSION, &[8]),
        Entry::shorts(PHOTOMETRIC, &[photometric]),
        Entry::shorts(SAMPLES_PER_PIXEL, &[samples]),
        Entry::shorts(PLANAR_CONFIG, &[1]),
    ];
    if index == 0 {
        // No version number: the bytes of a map stay the same across releases that do not
        // change it (the GDAL oracle fixture holds their hash).
        e.push(Entry::ascii(SOFTWARE, "geoff3d"));
    }
    e.extend([
        Entry::shorts(PREDICTOR, &[predictor]),
        Entry::shorts(TILE_WIDTH, &[TILE as u16]),
        Entry::shorts(TILE_LENGTH, &[TILE as u16]),
        Entry::offsets(TILE_OFFSETS, offsets, big),
        Entry::longs(TILE_BYTE_COUNTS, &counts),
    ]);
    if samples == 4 {
        // The fourth sample is unassociated alpha.
        e.push(Entry::shorts(EXTRA_SAMPLES, &[2]));
    }
    e.push(Entry::shorts(
        SAMPLE_FORMAT,
        &vec![format; samples as usize],
    ));
    if index == 0 {
        e.push(Entry::doubles(
            MODEL_PIXEL_SCALE,
            &[grid.cell, grid.cell, 0.0],
        ));
        e.push(Entry::doubles(
            MODEL_TIEPOINT,
            &[0.0, 0.0, 0.0, grid.west, grid.north, 0.0],
        ));
        e.push(Entry::shorts(
            GEO_KEY_DIRECTORY,
            &geo_keys(grid.epsg as u16, grid.vertical_epsg),
        ));
    }
    if let Pixels::Float32 { nodata, .. } = &level.pixels {
        e.push(Entry::ascii(GDAL_NODATA, &format_nodata(*nodata)));
    }
    e
}

/// GeoKeyDirectory (GeoTIFF 1.0, key revision 1.0): projected model, pixel-is-area, the
/// projected CRS by EPSG code, metres; the vertical CRS and its unit (metres) when known.
fn geo_keys(epsg: u16, vertical: Option<u16>) -> Vec<u16> {
    const GT_MODEL_TYPE: u16 = 1024;
    const GT_RASTER_TYPE: u16 = 1025;
    const PROJECTED_CS_TYPE: u16 = 3072;
    const PROJ_LINEAR_UNITS: u16 = 3076;
    const VERTICAL_CS_TYPE: u16 = 4096;
    const VERTICAL_UNITS: u16 = 4099;
    const METRE: u16 = 9001;
    let mut keys = vec![
        (GT_MODEL_TYPE, 1),
        (GT_RASTER_TYPE, 1),
        (PROJECTED_CS_TYPE, epsg),
        (PROJ_LINEAR_UNITS, METRE),
    ];
    if let Some(v) = vertical {
        keys.extend([(VERTICAL_CS_TYPE, v), (VERTICAL_UNITS, METRE)]);
    }
    let mut out = vec![1, 1, 0, keys.len() as u16];
    for (key, value) in keys {
        out.extend([key, 0, 1, value]);
    }
    out
}

/// GDAL's nodata text: the shortest decimal that reads back as the same float.
fn format_nodata(v: f32) -> String {
    if v.is_nan() {
        "nan".into()
    } else {
        format!("{v}")
    }
}

/// The files the GDAL oracle read (`scripts/make_cog_gdal_fixture.py`): name, width, height,
/// RGBA or not, vertical CRS; all on [`CHECK_GRID`] (with that vertical CRS); the rasters are
/// [`check_pattern`]s.
pub const CHECK_FILES: [(&str, usize, usize, bool, Option<u16>); 5] = [
    ("dsm_600x300.tif", 600, 300, false, None),
    ("ortho_257x40.tif", 257, 40, true, None),
    ("dsm_700x520.tif", 700, 520, false, None),
    ("dsm_msl_90x60.tif", 90, 60, false, Some(5714)),
    ("dsm_ellipsoidal_90x60.tif", 90, 60, false, Some(4979)),
];

/// The grid of [`CHECK_FILES`]: half-metre cells in UTM zone 32N.
pub const CHECK_GRID: GeoGrid = GeoGrid {
    epsg: 32632,
    west: 391_234.5,
    north: 4_991_876.25,
    cell: 0.5,
    vertical_epsg: None,
};

/// A deterministic raster for checking this writer against other readers (the tests and the
/// GDAL oracle script use the same one): a sloped surface with a ripple, holes of nodata or
/// transparency, `width` × `height`.
pub fn check_pattern(width: usize, height: usize, rgba: bool) -> Raster {
    let hole = |x: usize, y: usize| (x / 37 + y / 23).is_multiple_of(5) && (x * 7 + y * 3) % 11 < 4;
    let height_at = |x: usize, y: usize| {
        (250.0 + 0.05 * x as f64 - 0.02 * y as f64
            + ((x as f64) * 0.1).sin() * ((y as f64) * 0.07).cos()) as f32
    };
    let pixels = if rgba {
        Pixels::Rgba8 {
            pixels: (0..width * height)
                .map(|i| {
                    let (x, y) = (i % width, i / width);
                    if hole(x, y) {
                        [0; 4]
                    } else {
                        [(x % 256) as u8, (y % 256) as u8, ((x + y) % 256) as u8, 255]
                    }
                })
                .collect(),
        }
    } else {
        Pixels::Float32 {
            values: (0..width * height)
                .map(|i| {
                    let (x, y) = (i % width, i / width);
                    if hole(x, y) {
                        -9999.0
                    } else {
                        height_at(x, y)
                    }
                })
                .collect(),
            nodata: -9999.0,
        }
    };
    Raster {
        width,
        height,
        pixels,
    }
}
