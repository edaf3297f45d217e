//! Writes the LAZ-parts check files (the COPC check cloud coded in parts and put together) into
//! a folder, for the LASzip oracle (`scripts/make_laz_parts_fixture.py`):
//! `cargo run --release -p geoff3d-io --example laz_parts_check_files -- OUT_DIR`.

use geoff3d_io::laz_parts::{write_check_file, CHECK_FILES};
use std::path::PathBuf;

fn main() {
    let Some(out) = std::env::args().nth(1).map(PathBuf::from) else {
        eprintln!("usage: laz_parts_check_files OUT_DIR");
        std::process::exit(2);
    };
    std::fs::create_dir_all(&out).expect("create the output folder");
    for (name, rgb) in CHECK_FILES {
        let path = write_check_file(&out, name, rgb).expect("write");
        let bytes = std::fs::metadata(&path).expect("written").len();
        println!("{name}: {bytes} bytes");
    }
}
