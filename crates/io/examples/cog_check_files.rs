//! Writes the COG check files (the `check_pattern` rasters the tests use) into a folder, for
//! the GDAL oracle (`scripts/make_cog_gdal_fixture.py`):
//! `cargo run --release -p geoff3d-io --example cog_check_files -- OUT_DIR`.

use geoff3d_io::cog::{check_pattern, write_cog, GeoGrid, CHECK_FILES, CHECK_GRID};
use std::path::PathBuf;

fn main() {
    let Some(out) = std::env::args().nth(1).map(PathBuf::from) else {
        eprintln!("usage: cog_check_files OUT_DIR");
        std::process::exit(2);
    };
    std::fs::create_dir_all(&out).expect("create the output folder");
    for (name, w, h, rgba, vertical) in CHECK_FILES {
        let grid = GeoGrid {
            vertical_epsg: vertical,
            ..CHECK_GRID
        };
        let summary = write_cog(&out.join(name), &grid, check_pattern(w, h, rgba)).expect("write");
        println!("{name}: {:?}, {} bytes", summary.levels, summary.bytes);
    }
}
