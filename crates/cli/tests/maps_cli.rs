//! The maps as a user gets them: `reconstruct` writes dsm.tif and orthophoto.tif for a
//! georeferenced scene (not with --no-rasters), `geoff3d export dsm|ortho RUN_DIR` makes them
//! again with other settings and records them in report.json, and misuse gets clear errors.

mod common;

use common::*;
use geoff3d_io::cog::{read_geotiff, Pixels};
use std::path::Path;

fn synth(dir: &Path) {
    ok(&geoff3d()
        .args(["synth", "--preset", "block", "--seed", "6", "--views", "40"])
        .args(["--width", "128", "--height", "96", "--out"])
        .arg(dir)
        .output()
        .unwrap());
}

fn reconstruct(scene: &Path, out: &Path, extra: &[&str]) -> String {
    ok(&geoff3d()
        .arg("reconstruct")
        .arg(scene)
        .arg("--out")
        .arg(out)
        .args(["--max-views", "12"])
        .args(extra)
        .output()
        .unwrap())
}

fn report(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()
}

#[test]
fn reconstruct_writes_the_maps_and_export_remakes_them() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    synth(&scene);
    let run = dir.path().join("run");
    let stdout = reconstruct(&scene, &run, &[]);
    assert!(
        stdout.contains("dsm.tif: ") && stdout.contains("orthophoto.tif: "),
        "{stdout}"
    );
    let r = report(&run);
    let files = r["outputs"]["files"].as_array().unwrap();
    assert!(files.iter().any(|f| f == "dsm.tif") && files.iter().any(|f| f == "orthophoto.tif"));
    let (dsm_grid, dsm) = read_geotiff(&run.join("dsm.tif")).unwrap();
    let (ortho_grid, ortho) = read_geotiff(&run.join("orthophoto.tif")).unwrap();
    assert_eq!(dsm_grid.epsg, 32632);
    assert_eq!(
        (ortho_grid.west, ortho_grid.north),
        (dsm_grid.west, dsm_grid.north)
    );
    assert!(ortho_grid.cell <= dsm_grid.cell);
    assert!(
        matches!(dsm.pixels, Pixels::Float32 { .. })
            && matches!(ortho.pixels, Pixels::Rgba8 { .. })
    );
    assert_eq!(
        r["outputs"]["dsm"]["resolution_m"].as_f64(),
        Some(dsm_grid.cell)
    );

    // Coarser maps from the finished run.
    let out = ok(&geoff3d()
        .args(["export", "dsm", "--dsm-resolution", "5"])
        .arg(&run)
        .output()
        .unwrap());
    assert!(out.contains("cells of 5 m"), "{out}");
    let (grid, _) = read_geotiff(&run.join("dsm.tif")).unwrap();
    assert_eq!(grid.cell, 5.0);
    assert_eq!(
        report(&run)["outputs"]["dsm"]["resolution_m"].as_f64(),
        Some(5.0)
    );
    let out = ok(&geoff3d()
        .args(["export", "ortho", "--ortho-resolution", "2.5"])
        .arg(&run)
        .output()
        .unwrap());
    assert!(out.contains("cells of 2.5 m"), "{out}");
    let (grid, raster) = read_geotiff(&run.join("orthophoto.tif")).unwrap();
    assert_eq!(grid.cell, 2.5);
    let Pixels::Rgba8 { pixels } = raster.pixels else {
        panic!("RGBA")
    };
    let coloured = pixels.iter().filter(|p| p[3] == 255).count() as f64 / pixels.len() as f64;
    assert!(coloured > 0.8, "{coloured}");
    assert_eq!(
        report(&run)["outputs"]["ortho"]["resolution_m"].as_f64(),
        Some(2.5)
    );

    // No maps on request.
    let bare = dir.path().join("bare");
    let stdout = reconstruct(&scene, &bare, &["--no-rasters"]);
    assert!(!stdout.contains("dsm.tif"), "{stdout}");
    assert!(!bare.join("dsm.tif").exists() && !bare.join("orthophoto.tif").exists());

    // An orthophoto needs a DSM; export needs a finished run.
    let fail = geoff3d()
        .args(["export", "ortho"])
        .arg(&bare)
        .output()
        .unwrap();
    assert!(!fail.status.success());
    let err = String::from_utf8_lossy(&fail.stderr);
    assert!(err.contains("geoff3d export dsm"), "{err}");
    let fail = geoff3d()
        .args(["export", "dsm"])
        .arg(dir.path().join("nothing"))
        .output()
        .unwrap();
    assert!(!fail.status.success());
    let err = String::from_utf8_lossy(&fail.stderr);
    assert!(
        err.contains("cameras.json") && !err.contains("panicked"),
        "{err}"
    );
    let fail = geoff3d()
        .args(["export", "dsm", "--dsm-resolution", "0"])
        .arg(&run)
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&fail.stderr).contains("positive number of metres"));
}
