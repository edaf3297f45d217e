//! The maps as a user gets them: `reconstruct` writes dsm.tif, orthophoto.tif and
//! points.copc.laz for a georeferenced scene (not with --no-rasters / --no-copc) and the
//! report.html page, `geoff3d export dsm|ortho|copc|report RUN_DIR` makes them again (with
//! other settings) and records them in report.json, and misuse gets clear errors.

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

    // The streaming cloud holds every fused point, in the LAZ's CRS.
    assert!(stdout.contains("points.copc.laz: "), "{stdout}");
    let copc = geoff3d_io::copc::read_copc(&run.join("points.copc.laz")).unwrap();
    let points: usize = copc.nodes.iter().map(|n| n.points.len()).sum();
    assert_eq!(points as u64, r["counts"]["points"].as_u64().unwrap());
    assert_eq!(r["outputs"]["copc"]["points"].as_u64(), Some(points as u64));
    assert!(copc.wkt.contains("UTM zone 32N"));
    assert!(files.iter().any(|f| f == "points.copc.laz"));

    // The page: every section, pictures inline, nothing fetched from elsewhere.
    let page = std::fs::read_to_string(run.join("report.html")).unwrap();
    for section in [
        "<h2>Plan</h2>",
        "<h2>Maps</h2>",
        "<h2>Camera positions against the priors</h2>",
        "<h2>Stage timings</h2>",
        "<h2>Chunks</h2>",
        "<h2>Exclusions, failures and notes</h2>",
    ] {
        assert!(page.contains(section), "{section}");
    }
    assert_eq!(page.matches("src=\"data:image/png;base64,").count(), 3);
    assert!(!page.contains("<script") && !page.contains("http://") && !page.contains("https://"));
    let cameras = r["counts"]["cameras_written"].as_u64().unwrap();
    assert!(
        page.contains(&format!("cameras with a prior</td><td>{cameras}</td>")),
        "residuals of every camera"
    );
    assert!(page.contains("No metrics.json"));
    assert!(files.iter().any(|f| f == "report.html"));
    // eval beside the run adds its metrics to the page.
    ok(&geoff3d()
        .arg("eval")
        .arg(&run)
        .arg("--gt")
        .arg(&scene)
        .output()
        .unwrap());
    let page = std::fs::read_to_string(run.join("report.html")).unwrap();
    assert!(
        page.contains("<span>ate_rmse</span>"),
        "metrics on the page"
    );

    // export copc remakes the file from the run's cloud (the same bytes: converted to UTM in
    // the runs of points the run recorded); export report the page.
    let copc_before = std::fs::read(run.join("points.copc.laz")).unwrap();
    std::fs::remove_file(run.join("points.copc.laz")).unwrap();
    let out = ok(&geoff3d()
        .args(["export", "copc"])
        .arg(&run)
        .output()
        .unwrap());
    assert!(out.contains("octree nodes"), "{out}");
    assert!(
        std::fs::read(run.join("points.copc.laz")).unwrap() == copc_before,
        "export copc remade other bytes"
    );
    let again = geoff3d_io::copc::read_copc(&run.join("points.copc.laz")).unwrap();
    assert_eq!(
        again.nodes.iter().map(|n| n.points.len()).sum::<usize>(),
        points
    );
    std::fs::remove_file(run.join("report.html")).unwrap();
    let out = ok(&geoff3d()
        .args(["export", "report"])
        .arg(&run)
        .output()
        .unwrap());
    assert!(
        out.contains("report.html") && run.join("report.html").exists(),
        "{out}"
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
    assert_eq!(report(&run)["outputs"]["ortho"]["bands"].as_u64(), Some(1));
    // With room for a few images only, the rows come in bands: the same file.
    let one_pass = std::fs::read(run.join("orthophoto.tif")).unwrap();
    let banded = geoff3d()
        .args(["export", "ortho", "--ortho-resolution", "2.5"])
        .args(["--ortho-image-memory", "0.001"])
        .arg(&run)
        .output()
        .unwrap();
    ok(&banded);
    let notes = String::from_utf8_lossy(&banded.stderr);
    assert!(notes.contains("bands of rows"), "{notes}");
    assert!(report(&run)["outputs"]["ortho"]["bands"].as_u64().unwrap() > 1);
    assert!(std::fs::read(run.join("orthophoto.tif")).unwrap() == one_pass);
    // Less than the images one block of rows needs: refused, saying what to change.
    let fail = geoff3d()
        .args(["export", "ortho", "--ortho-image-memory", "0.00001"])
        .arg(&run)
        .output()
        .unwrap();
    assert!(!fail.status.success());
    let err = String::from_utf8_lossy(&fail.stderr);
    assert!(err.contains("raise --ortho-image-memory"), "{err}");
    // No image readable: refused, with the first reason.
    let blind = dir.path().join("blind");
    for sub in ["", "cams", "depth", "images"] {
        std::fs::create_dir_all(blind.join(sub)).unwrap();
        for entry in std::fs::read_dir(scene.join(sub)).unwrap() {
            let entry = entry.unwrap();
            if entry.file_type().unwrap().is_file() {
                let to = blind.join(sub).join(entry.file_name());
                if sub == "images" {
                    std::fs::write(to, b"not an image").unwrap();
                } else {
                    std::fs::copy(entry.path(), to).unwrap();
                }
            }
        }
    }
    let fail = geoff3d()
        .args(["export", "ortho", "--scene"])
        .arg(&blind)
        .arg(&run)
        .output()
        .unwrap();
    assert!(!fail.status.success());
    let err = String::from_utf8_lossy(&fail.stderr);
    assert!(
        err.contains("images it needs could be read (the first: "),
        "{err}"
    );
    let fail = geoff3d()
        .args(["export", "ortho", "--ortho-image-memory", "0"])
        .arg(&run)
        .output()
        .unwrap();
    assert!(!fail.status.success());
    let err = String::from_utf8_lossy(&fail.stderr);
    assert!(err.contains("expected a positive number of GiB"), "{err}");

    // No maps on request.
    let bare = dir.path().join("bare");
    let stdout = reconstruct(&scene, &bare, &["--no-rasters", "--no-copc"]);
    assert!(!stdout.contains("dsm.tif"), "{stdout}");
    assert!(!bare.join("dsm.tif").exists() && !bare.join("orthophoto.tif").exists());
    assert!(!bare.join("points.copc.laz").exists());
    let page = std::fs::read_to_string(bare.join("report.html")).unwrap();
    assert!(page.contains("No maps in this run"));

    // Parallel chunks need level-synchronous propagation.
    let fail = geoff3d()
        .arg("reconstruct")
        .arg(&scene)
        .arg("--out")
        .arg(dir.path().join("workers"))
        .args(["--workers", "2"])
        .output()
        .unwrap();
    assert!(!fail.status.success());
    let err = String::from_utf8_lossy(&fail.stderr);
    assert!(err.contains("--propagation-order level"), "{err}");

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
