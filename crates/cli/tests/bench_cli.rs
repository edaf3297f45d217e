//! The setting studies as a user runs them, on tiny scenes: `geoff3d bench priors` and
//! `geoff3d bench chunk-size` print one row per predictor and setting with every metric; the
//! scale model (`geoff3d bench distributed`) adds its parts up.

mod common;

use common::*;

/// The cells of the table row whose label starts with `label`.
fn row<'a>(table: &'a str, label: &str) -> Vec<&'a str> {
    let line = table
        .lines()
        .find(|l| l.starts_with(&format!("| {label}")))
        .unwrap_or_else(|| panic!("no row {label:?} in\n{table}"));
    line.trim_matches('|')
        .split('|')
        .map(str::trim)
        .skip(1)
        .collect()
}

/// The mean of a `mean ± sd` cell.
fn mean(cell: &str) -> f64 {
    cell.split(" ± ")
        .next()
        .and_then(|m| m.parse().ok())
        .unwrap_or_else(|| panic!("{cell:?} is not `mean ± sd`"))
}

fn tiny_study(dir: &std::path::Path, views: usize) -> Vec<String> {
    let views = views.to_string();
    [
        "--scenes",
        "block",
        "--seeds",
        "0,1,2",
        "--block-views",
        &views,
        "--width",
        "64",
        "--height",
        "48",
        "--work",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([dir.display().to_string()])
    .collect()
}

#[test]
fn the_prior_study_rows_every_condition_and_the_network_sees_the_priors() {
    let dir = tempfile::tempdir().unwrap();
    // 32 views: more than one chunk of 30, so two chunks and a seam between them.
    let out = ok(&geoff3d()
        .args(["bench", "priors", "--predictors", "trained-small"])
        .args(tiny_study(dir.path(), 32))
        .output()
        .unwrap());
    let default = row(&out, "trained-small, default noise");
    let doubled = row(&out, "trained-small, 2× noise");
    let no_rotation = row(&out, "trained-small, translation priors only");
    assert_eq!(default.len(), 5, "{out}");
    for r in [&default, &doubled, &no_rotation] {
        assert!(r.iter().all(|c| mean(c).is_finite()), "{out}");
    }
    // The network takes the priors as inputs: other priors, other geometry.
    assert_ne!(default, no_rotation, "{out}");
    assert_ne!(default, doubled, "{out}");
}

#[test]
fn the_chunk_size_study_times_and_measures_the_network() {
    let dir = tempfile::tempdir().unwrap();
    let out = ok(&geoff3d()
        .args(["bench", "chunk-size", "--sizes", "6,12"])
        .args(["--predictors", "trained-small"])
        .args(tiny_study(dir.path(), 16))
        .output()
        .unwrap());
    let small = row(&out, "trained-small, M = 6");
    let large = row(&out, "trained-small, M = 12");
    assert_eq!(small.len(), 6, "{out}");
    // More views per chunk: fewer chunks, each slower.
    assert!(mean(small[2]) > mean(large[2]), "{out}");
    assert!(mean(large[3]) > 0.0 && mean(small[3]) > 0.0, "{out}");
    if cfg!(target_os = "linux") {
        // The network's activations for 12 views exceed those for 6.
        assert!(mean(large[5]) > mean(small[5]), "{out}");
    }
    let bad = geoff3d()
        .args(["bench", "chunk-size", "--sizes", "1"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("at least 2"));
}

/// `geoff3d bench distributed`: on one GPU every task runs one after the other, so the wall
/// time is every chunk, every task and the finish added up; more GPUs never take longer.
#[test]
fn the_scale_model_adds_up_on_one_gpu() {
    let out = ok(&geoff3d()
        .args(["bench", "distributed", "--views", "2000", "--gpus", "1,8"])
        .args([
            "--chunk-seconds",
            "2",
            "--finish-seconds-per-1000-views",
            "10",
        ])
        .args(["--band-seconds-per-1000-views", "3"])
        .args(["--copc-seconds-per-1000-views", "5"])
        .args(["--ortho-seconds-per-1000-views", "7"])
        .output()
        .unwrap());
    let cells = row(&out, "2000");
    let header: Vec<&str> = out
        .lines()
        .find(|l| l.starts_with("| views"))
        .unwrap()
        .trim_matches('|')
        .split('|')
        .map(str::trim)
        .collect();
    assert_eq!(header.len(), cells.len() + 1, "{out}");
    let value = |name: &str| -> f64 {
        let at = header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("{name}"));
        cells[at - 1].parse().unwrap()
    };
    assert_eq!(value("band work (s)"), 6.0);
    assert_eq!(value("COPC part work (s)"), 10.0);
    assert_eq!(value("orthophoto part work (s)"), 14.0);
    assert_eq!(value("one-machine finish (s)"), 20.0);
    let chunks = value("chunks");
    assert_eq!(value("1 GPU (s)"), 2.0 * chunks + 6.0 + 10.0 + 14.0 + 20.0);
    assert!(value("8 GPUs (s)") < value("1 GPU (s)"));
}
