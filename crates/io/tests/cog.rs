//! The Cloud-Optimized GeoTIFF writer read back by an independent decoder (the `tiff` crate):
//! pixels, overviews, georeference keys, nodata, and the COG byte layout.

use geoff3d_io::cog::{
    check_pattern, write_cog, GeoGrid, Pixels, Raster, CHECK_FILES, CHECK_GRID, TILE,
};
use std::fs::File;
use tiff::decoder::{Decoder, DecodingResult};
use tiff::tags::Tag;

const GRID: GeoGrid = CHECK_GRID;

/// Every image (full resolution, then overviews) of a file: size and decoded samples.
fn read_all(path: &std::path::Path) -> Vec<(u32, u32, DecodingResult)> {
    let mut dec = Decoder::new(File::open(path).unwrap()).unwrap();
    let mut out = Vec::new();
    loop {
        let (w, h) = dec.dimensions().unwrap();
        out.push((w, h, dec.read_image().unwrap()));
        if !dec.more_images() {
            return out;
        }
        dec.next_image().unwrap();
    }
}

#[test]
fn float_dsm_reads_back_with_overviews_and_georeference() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dsm.tif");
    let raster = check_pattern(600, 300, false);
    let summary = write_cog(&path, &GRID, raster.clone()).unwrap();
    assert_eq!(summary.levels, vec![(600, 300), (300, 150), (150, 75)]);
    assert!(!summary.bigtiff);
    assert_eq!(summary.bytes, std::fs::metadata(&path).unwrap().len());
    let images = read_all(&path);
    assert_eq!(images.len(), 3);
    let Pixels::Float32 { values, nodata } = &raster.pixels else {
        unreachable!()
    };
    match &images[0] {
        (600, 300, DecodingResult::F32(v)) => assert_eq!(v, values),
        other => panic!("full resolution: {:?}", (other.0, other.1)),
    }
    // The first overview cell is the mean of the 2 × 2 valid cells under it.
    let DecodingResult::F32(ov) = &images[1].2 else {
        panic!("float overview")
    };
    let under: Vec<f32> = [0, 1, 600, 601]
        .iter()
        .map(|&i| values[i])
        .filter(|v| v != nodata)
        .collect();
    let mean = under.iter().map(|&v| v as f64).sum::<f64>() / under.len() as f64;
    assert_eq!(ov[0], mean as f32);

    let mut dec = Decoder::new(File::open(&path).unwrap()).unwrap();
    assert_eq!(dec.get_tag_u32(Tag::TileWidth).unwrap(), TILE as u32);
    assert_eq!(dec.get_tag_u32(Tag::Predictor).unwrap(), 3);
    assert_eq!(
        dec.get_tag_f64_vec(Tag::ModelTiepointTag).unwrap(),
        vec![0.0, 0.0, 0.0, GRID.west, GRID.north, 0.0]
    );
    assert_eq!(
        dec.get_tag_f64_vec(Tag::ModelPixelScaleTag).unwrap(),
        vec![0.5, 0.5, 0.0]
    );
    let keys = dec.get_tag_u16_vec(Tag::GeoKeyDirectoryTag).unwrap();
    // (key, location 0, count 1, value): projected model, pixel-is-area, EPSG 32632, metres.
    assert_eq!(
        &keys[4..],
        &[1024, 0, 1, 1, 1025, 0, 1, 1, 3072, 0, 1, 32632, 3076, 0, 1, 9001]
    );
    assert_eq!(
        dec.get_tag_ascii_string(Tag::from_u16_exhaustive(42113))
            .unwrap(),
        "-9999"
    );
}

#[test]
fn rgba_orthophoto_reads_back_with_alpha() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ortho.tif");
    let raster = check_pattern(257, 40, true);
    let summary = write_cog(&path, &GRID, raster.clone()).unwrap();
    assert_eq!(summary.levels, vec![(257, 40), (129, 20)]);
    let images = read_all(&path);
    let Pixels::Rgba8 { pixels } = &raster.pixels else {
        unreachable!()
    };
    let flat: Vec<u8> = pixels.iter().flatten().copied().collect();
    match &images[0].2 {
        DecodingResult::U8(v) => assert_eq!(v, &flat),
        _ => panic!("8-bit samples"),
    }
    let mut dec = Decoder::new(File::open(&path).unwrap()).unwrap();
    assert_eq!(dec.get_tag_u32(Tag::ExtraSamples).unwrap(), 2);
    assert_eq!(dec.get_tag_u32(Tag::PhotometricInterpretation).unwrap(), 2);
}

/// GDAL's COG rules: every directory before the pixel data, the overviews' tiles before the
/// full resolution's, each level's tiles in order.
#[test]
fn layout_is_cloud_optimized() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dsm.tif");
    write_cog(&path, &GRID, check_pattern(700, 520, false)).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let u32_at = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
    let mut dec = Decoder::new(File::open(&path).unwrap()).unwrap();
    let mut first_offsets = Vec::new();
    let mut ifd = u32_at(4);
    let mut last_ifd_end = 0;
    loop {
        let offsets = dec.get_tag_u64_vec(Tag::TileOffsets).unwrap();
        assert!(offsets.windows(2).all(|w| w[0] < w[1]), "tiles in order");
        first_offsets.push(offsets[0]);
        let entries = u16::from_le_bytes([bytes[ifd], bytes[ifd + 1]]) as usize;
        let next = u32_at(ifd + 2 + 12 * entries);
        last_ifd_end = last_ifd_end.max(ifd + 2 + 12 * entries + 4);
        if !dec.more_images() {
            assert_eq!(next, 0);
            break;
        }
        assert!(next > ifd, "directories in file order");
        ifd = next;
        dec.next_image().unwrap();
    }
    assert_eq!(first_offsets.len(), 3);
    assert!(first_offsets.iter().all(|&o| o as usize >= last_ifd_end));
    assert!(
        first_offsets.windows(2).all(|w| w[0] > w[1]),
        "smallest overview first"
    );
}

#[test]
fn output_does_not_depend_on_the_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let write = |threads: usize, name: &str| {
        let path = dir.path().join(name);
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| write_cog(&path, &GRID, check_pattern(530, 610, true)).unwrap());
        std::fs::read(path).unwrap()
    };
    assert_eq!(write(1, "a.tif"), write(3, "b.tif"));
}

#[test]
fn geotiffs_read_back_with_their_grid() {
    let dir = tempfile::tempdir().unwrap();
    for rgba in [false, true] {
        let path = dir.path().join("m.tif");
        let raster = check_pattern(300, 270, rgba);
        write_cog(&path, &GRID, raster.clone()).unwrap();
        let (grid, back) = geoff3d_io::cog::read_geotiff(&path).unwrap();
        assert_eq!(grid, GRID);
        assert_eq!(back, raster);
    }
    std::fs::write(dir.path().join("x.tif"), b"II*\0junk").unwrap();
    let err = geoff3d_io::cog::read_geotiff(&dir.path().join("x.tif"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("x.tif"), "{err}");
}

#[test]
fn bad_rasters_are_refused_with_the_file_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.tif");
    let short = Raster {
        width: 4,
        height: 4,
        pixels: Pixels::Float32 {
            values: vec![0.0; 15],
            nodata: -9999.0,
        },
    };
    let err = write_cog(&path, &GRID, short).unwrap_err().to_string();
    assert!(
        err.contains("bad.tif") && err.contains("15 samples"),
        "{err}"
    );
    let bad_grid = GeoGrid { cell: 0.0, ..GRID };
    assert!(write_cog(&path, &bad_grid, check_pattern(4, 4, false)).is_err());
    assert!(!path.exists());
}

/// GDAL read these exact bytes (the fixture's SHA-256) and found a valid COG in EPSG:32632 with
/// the expected geotransform, tiles, compression, predictor, overviews and nodata: see
/// scripts/make_cog_gdal_fixture.py. Writing the same rasters again gives the same bytes.
#[test]
fn gdal_read_these_exact_files() {
    let fixture: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/cog_gdal.json"
        ))
        .unwrap(),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    for (name, w, h, rgba, vertical) in CHECK_FILES {
        let grid = GeoGrid {
            vertical_epsg: vertical,
            ..CHECK_GRID
        };
        let gdal = &fixture["files"][name];
        let path = dir.path().join(name);
        write_cog(&path, &grid, check_pattern(w, h, rgba)).unwrap();
        assert_eq!(
            gdal["sha256"],
            sha256_hex(&std::fs::read(&path).unwrap()),
            "{name}"
        );
        assert_eq!(gdal["cog_valid"], true, "{name}: {}", gdal["cog_errors"]);
        assert_eq!(
            gdal["cog_warnings"].as_array().map(Vec::len),
            Some(0),
            "{name}"
        );
        assert_eq!(gdal["epsg"], CHECK_GRID.epsg, "{name}");
        // GDAL sees the heights' CRS: MSL height by its EPSG code, the WGS 84 ellipsoid as
        // the third axis of a 3D CRS.
        match vertical {
            Some(5714) => assert_eq!(gdal["vertical_epsg"], 5714, "{name}"),
            Some(4979) => assert_eq!(gdal["vertical"], "Ellipsoidal height", "{name}"),
            _ => assert!(gdal["vertical"].is_null(), "{name}"),
        }
        let (read_grid, _) = geoff3d_io::cog::read_geotiff(&path).unwrap();
        assert_eq!(read_grid, grid, "{name}");
        let t: Vec<f64> = serde_json::from_value(gdal["transform"].clone()).unwrap();
        assert_eq!(
            t,
            vec![0.5, 0.0, CHECK_GRID.west, 0.0, -0.5, CHECK_GRID.north],
            "{name}"
        );
        assert_eq!(
            (gdal["width"].as_u64(), gdal["height"].as_u64()),
            (Some(w as u64), Some(h as u64))
        );
        assert_eq!(gdal["compression"], "deflate");
        assert_eq!(gdal["block_shapes"][0], serde_json::json!([256, 256]));
        if rgba {
            assert_eq!(
                gdal["color_interp"],
                serde_json::json!(["red", "green", "blue", "alpha"])
            );
        } else {
            assert_eq!(gdal["nodata"], -9999.0);
            assert_eq!(gdal["dtypes"][0], "float32");
        }
    }
}

fn sha256_hex(data: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(data)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}
