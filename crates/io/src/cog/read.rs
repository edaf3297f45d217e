//! Reading a north-up GeoTIFF back (the maps this crate writes, or any single-tie-point
//! GeoTIFF with a projected EPSG CRS): full-resolution samples, grid and nodata. Used to score
//! maps against ground truth and to preview them; decoding is the `tiff` crate's.

use super::{GeoGrid, Pixels, Raster};
use crate::error::{IoError, Result};
use std::path::Path;
use tiff::decoder::{Decoder, DecodingResult, Limits};
use tiff::tags::Tag;

const PROJECTED_CS_TYPE: u16 = 3072;
const VERTICAL_CS_TYPE: u16 = 4096;
const GDAL_NODATA: u16 = 42113;

type FileDecoder = Decoder<std::io::BufReader<std::fs::File>>;

/// A decoder on the file's first image; the maps' sizes are bounded by their writer, not by
/// the decoder's default limits.
fn open(path: &Path) -> Result<FileDecoder> {
    let file = std::fs::File::open(path).map_err(|e| IoError::io(path, e))?;
    Ok(Decoder::new(std::io::BufReader::new(file))
        .map_err(|e| IoError::format(path, format!("not a readable TIFF: {e}")))?
        .with_limits(Limits::unlimited()))
}

/// The full-resolution image of a GeoTIFF: Float32 single band, or 8-bit RGBA.
pub fn read_geotiff(path: &Path) -> Result<(GeoGrid, Raster)> {
    let fail = |m: String| IoError::format(path, m);
    let tiff_err = |e: tiff::TiffError| fail(format!("not a readable TIFF: {e}"));
    let mut dec = open(path)?;
    let (w, h) = dec.dimensions().map_err(tiff_err)?;
    let tie = dec
        .get_tag_f64_vec(Tag::ModelTiepointTag)
        .map_err(|_| fail("no ModelTiepoint: not a GeoTIFF".into()))?;
    let scale = dec
        .get_tag_f64_vec(Tag::ModelPixelScaleTag)
        .map_err(|_| fail("no ModelPixelScale: not a north-up GeoTIFF".into()))?;
    if tie.len() < 6 || scale.len() < 2 || tie[0] != 0.0 || tie[1] != 0.0 {
        return Err(fail(format!(
            "unsupported georeference: tie point {tie:?}, scale {scale:?}"
        )));
    }
    if scale[0] != scale[1] {
        return Err(fail(format!(
            "cells are not square: {} × {} m",
            scale[0], scale[1]
        )));
    }
    let keys = dec
        .get_tag_u16_vec(Tag::GeoKeyDirectoryTag)
        .map_err(|_| fail("no GeoKeyDirectory".into()))?;
    let epsg = keys
        .get(4..)
        .unwrap_or_default()
        .chunks_exact(4)
        .find(|k| k[0] == PROJECTED_CS_TYPE && k[1] == 0)
        .map(|k| k[3] as u32)
        .ok_or_else(|| fail("no projected CRS (ProjectedCSTypeGeoKey)".into()))?;
    let vertical_epsg = keys
        .get(4..)
        .unwrap_or_default()
        .chunks_exact(4)
        .find(|k| k[0] == VERTICAL_CS_TYPE && k[1] == 0)
        .map(|k| k[3]);
    let nodata = dec
        .get_tag_ascii_string(Tag::from_u16_exhaustive(GDAL_NODATA))
        .ok()
        .and_then(|s| s.trim().parse::<f32>().ok());
    let grid = GeoGrid {
        epsg,
        west: tie[3],
        north: tie[4],
        cell: scale[0],
        vertical_epsg,
    };
    let (width, height) = (w as usize, h as usize);
    let pixels = decode(&mut dec, width, height, nodata.unwrap_or(f32::NAN), &fail)?;
    Ok((
        grid,
        Raster {
            width,
            height,
            pixels,
        },
    ))
}

/// The samples of the decoder's current image.
fn decode<R: std::io::Read + std::io::Seek>(
    dec: &mut Decoder<R>,
    width: usize,
    height: usize,
    nodata: f32,
    fail: &dyn Fn(String) -> IoError,
) -> Result<Pixels> {
    match dec
        .read_image()
        .map_err(|e| fail(format!("not a readable TIFF: {e}")))?
    {
        DecodingResult::F32(values) => Ok(Pixels::Float32 { values, nodata }),
        DecodingResult::U8(bytes) if bytes.len() == 4 * width * height => Ok(Pixels::Rgba8 {
            pixels: bytes
                .chunks_exact(4)
                .map(|c| [c[0], c[1], c[2], c[3]])
                .collect(),
        }),
        _ => Err(fail("expected one Float32 band or 8-bit RGBA".into())),
    }
}

/// The largest level of a GeoTIFF (full resolution or overview) whose longest side is at most
/// `max_side`, or the smallest level there is: a preview without decoding the whole map.
pub fn read_geotiff_preview(path: &Path, max_side: usize) -> Result<Raster> {
    let fail = |m: String| IoError::format(path, m);
    let tiff_err = |e: tiff::TiffError| fail(format!("not a readable TIFF: {e}"));
    let mut dec = open(path)?;
    let nodata = dec
        .get_tag_ascii_string(Tag::from_u16_exhaustive(GDAL_NODATA))
        .ok()
        .and_then(|s| s.trim().parse::<f32>().ok())
        .unwrap_or(f32::NAN);
    loop {
        let (w, h) = dec.dimensions().map_err(tiff_err)?;
        if (w.max(h) as usize) <= max_side || !dec.more_images() {
            let (width, height) = (w as usize, h as usize);
            let pixels = decode(&mut dec, width, height, nodata, &fail)?;
            return Ok(Raster {
                width,
                height,
                pixels,
            });
        }
        dec.next_image().map_err(tiff_err)?;
    }
}
