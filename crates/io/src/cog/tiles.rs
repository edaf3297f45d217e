//! Cutting one raster level into TIFF tiles and encoding each: the horizontal predictor that
//! suits the samples (TIFF Predictor 2 for bytes, 3 for floats), then DEFLATE (zlib stream,
//! TIFF compression 8). Tiles are independent, so they are encoded in parallel; the output is
//! in tile order whatever the number of threads.

use super::Raster as Level;
use rayon::prelude::*;
use std::io::Write;

/// DEFLATE level: 3 writes a 2,000-view orthophoto about 10% faster than zlib's default 6 for
/// 5% more bytes (level 1: 35% more bytes for another 5%).
const DEFLATE_LEVEL: u32 = 3;

/// The encoded tiles of a level, row by row of tiles.
pub fn encode_level(level: &Level, tile: usize) -> Vec<Vec<u8>> {
    let across = level.width.div_ceil(tile);
    let down = level.height.div_ceil(tile);
    (0..across * down)
        .into_par_iter()
        .map(|t| {
            let (tx, ty) = (t % across, t / across);
            let raw = tile_bytes(level, tx * tile, ty * tile, tile);
            deflate(&raw)
        })
        .collect()
}

/// One tile's predicted bytes. Tiles are full size: the part beyond the raster's edge is the
/// fill value (nodata, or transparent black).
fn tile_bytes(level: &Level, x0: usize, y0: usize, tile: usize) -> Vec<u8> {
    match &level.pixels {
        super::Pixels::Float32 { values, nodata } => {
            let mut out = Vec::with_capacity(tile * tile * 4);
            let mut row = vec![*nodata; tile];
            for y in y0..y0 + tile {
                row.fill(*nodata);
                if y < level.height {
                    let n = tile.min(level.width.saturating_sub(x0));
                    row[..n].copy_from_slice(&values[y * level.width + x0..][..n]);
                }
                out.extend(float_predicted_row(&row));
            }
            out
        }
        super::Pixels::Rgba8 { pixels } => {
            let mut out = Vec::with_capacity(tile * tile * 4);
            let mut row = vec![[0u8; 4]; tile];
            for y in y0..y0 + tile {
                row.fill([0; 4]);
                if y < level.height {
                    let n = tile.min(level.width.saturating_sub(x0));
                    row[..n].copy_from_slice(&pixels[y * level.width + x0..][..n]);
                }
                out.extend(byte_predicted_row(&row));
            }
            out
        }
    }
}

/// TIFF Predictor 2 on interleaved 4-sample pixels: each sample minus the same sample of the
/// pixel to its left, modulo 256.
fn byte_predicted_row(row: &[[u8; 4]]) -> Vec<u8> {
    let mut out = Vec::with_capacity(row.len() * 4);
    let mut prev = [0u8; 4];
    for (x, p) in row.iter().enumerate() {
        for c in 0..4 {
            out.push(if x == 0 {
                p[c]
            } else {
                p[c].wrapping_sub(prev[c])
            });
        }
        prev = *p;
    }
    out
}

/// TIFF Predictor 3 (Adobe's floating-point predictor): the row's bytes regrouped by
/// significance, most significant first, then each byte minus the one before it.
fn float_predicted_row(row: &[f32]) -> Vec<u8> {
    let w = row.len();
    let mut planes = vec![0u8; 4 * w];
    for (x, v) in row.iter().enumerate() {
        for (j, b) in v.to_be_bytes().into_iter().enumerate() {
            planes[j * w + x] = b;
        }
    }
    for i in (1..planes.len()).rev() {
        planes[i] = planes[i].wrapping_sub(planes[i - 1]);
    }
    planes
}

fn deflate(raw: &[u8]) -> Vec<u8> {
    let mut enc = flate2::write::ZlibEncoder::new(
        Vec::with_capacity(raw.len() / 2),
        flate2::Compression::new(DEFLATE_LEVEL),
    );
    // Writing to a Vec cannot fail.
    enc.write_all(raw).expect("deflate into memory");
    enc.finish().expect("deflate into memory")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Undo Predictor 3 as a reader does (cumulative sum, then bytes back into floats).
    fn undo_float_prediction(mut planes: Vec<u8>) -> Vec<f32> {
        for i in 1..planes.len() {
            planes[i] = planes[i].wrapping_add(planes[i - 1]);
        }
        let w = planes.len() / 4;
        (0..w)
            .map(|x| {
                f32::from_be_bytes([
                    planes[x],
                    planes[w + x],
                    planes[2 * w + x],
                    planes[3 * w + x],
                ])
            })
            .collect()
    }

    #[test]
    fn float_prediction_round_trips() {
        let row = vec![12.5f32, -9999.0, 0.0, 1e-7, 431.25, f32::MAX];
        assert_eq!(undo_float_prediction(float_predicted_row(&row)), row);
    }

    #[test]
    fn byte_prediction_is_the_left_difference() {
        let row = [[10, 20, 30, 255], [12, 18, 30, 0]];
        assert_eq!(
            byte_predicted_row(&row),
            vec![10, 20, 30, 255, 2, 254, 0, 1]
        );
    }
}
