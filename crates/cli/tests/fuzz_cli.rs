//! `geoff3d bench fuzz` with a small iteration budget: no parser panics, and every target
//! still both accepts and refuses inputs (a target that only ever refuses no longer reaches
//! the parser's inner code; one that only accepts is not being fuzzed).

mod common;

use common::*;

use std::path::PathBuf;
use std::process::Command;

/// Inputs per target (the seeds first). The whole run takes about 13 s at the test profile's
/// opt-level 1 on the 2-core development machine, most of it in the `.pth` target (each input
/// is a 1.9 MB checkpoint whose every tensor is loaded).
const ITERATIONS: &str = "500";

const TARGETS: [&str; 13] = [
    "jpeg_headers",
    "jpeg_meta",
    "rgb",
    "xmp",
    "ply",
    "las",
    "laz",
    "cams",
    "priors_csv",
    "npy",
    "chunk_artifact",
    "safetensors",
    "pth",
];

fn fuzz() -> Command {
    let mut cmd = geoff3d();
    cmd.args(["bench", "fuzz"])
        .arg("--images")
        .arg(shared().join("data/mirafiori/images"))
        .arg("--pth-fixtures")
        .arg(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../model/tests/fixtures"));
    cmd
}

/// One row of the table: the target and its integer columns (seed inputs, iterations,
/// accepted, rejected, panics, contained panics).
struct Row {
    target: String,
    counts: Vec<u64>,
}

fn rows(table: &str) -> Vec<Row> {
    table
        .lines()
        .filter(|l| l.starts_with("| ") && !l.starts_with("| target"))
        .map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            Row {
                target: cells[1].to_string(),
                counts: cells[3..9].iter().map(|c| c.parse().unwrap()).collect(),
            }
        })
        .collect()
}

#[test]
fn every_parser_survives_the_fuzzer_and_is_exercised() {
    let out = fuzz().args(["--iterations", ITERATIONS]).output().unwrap();
    let table = ok(&out);
    let rows = rows(&table);
    let names: Vec<&str> = rows.iter().map(|r| r.target.as_str()).collect();
    assert_eq!(names, TARGETS, "{table}");
    for r in &rows {
        let [seeds, iterations, accepted, rejected, panics, _contained] = r.counts[..] else {
            panic!("{table}");
        };
        assert!(
            seeds > 0 && iterations == ITERATIONS.parse().unwrap(),
            "{table}"
        );
        assert_eq!(accepted + rejected + panics, iterations, "{table}");
        assert_eq!(panics, 0, "{}: {table}", r.target);
        assert!(accepted > 0 && rejected > 0, "{}: {table}", r.target);
    }
}

#[test]
fn runs_are_reproducible_and_targets_are_checked() {
    let run = || {
        let out = fuzz()
            .args([
                "--targets",
                "npy,cams",
                "--iterations",
                "400",
                "--seed",
                "3",
            ])
            .output()
            .unwrap();
        let table = ok(&out);
        rows(&table)
            .into_iter()
            .map(|r| (r.target, r.counts))
            .collect::<Vec<_>>()
    };
    let first = run();
    assert_eq!(first.len(), 2);
    assert_eq!(first, run());

    let out = fuzz().args(["--targets", "nope"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("unknown fuzz target") && err.contains("jpeg_meta"),
        "{err}"
    );
}
