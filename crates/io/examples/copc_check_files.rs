//! Writes the COPC check files (the `check_cloud` points the tests use) into a folder, for the
//! laspy oracle (`scripts/make_copc_laspy_fixture.py`):
//! `cargo run --release -p geoff3d-io --example copc_check_files -- OUT_DIR`.

use geoff3d_io::copc::{check_cloud, check_wkt, write_copc, CHECK_CLOUDS};
use std::path::PathBuf;

fn main() {
    let Some(out) = std::env::args().nth(1).map(PathBuf::from) else {
        eprintln!("usage: copc_check_files OUT_DIR");
        std::process::exit(2);
    };
    std::fs::create_dir_all(&out).expect("create the output folder");
    for (name, n, rgb) in CHECK_CLOUDS {
        let (points, colors) = check_cloud(n);
        let colors = rgb.then_some(colors.as_slice());
        let s = write_copc(&out.join(name), &points, colors, &check_wkt()).expect("write");
        println!(
            "{name}: {} points in {} nodes, levels 0-{}, {} bytes",
            s.points, s.nodes, s.deepest_level, s.bytes
        );
    }
}
