//! The COPC writer read back three ways: by laspy's COPC reader (the recorded oracle), by this
//! crate's node-by-node reader, and by the `las` crate as a plain LAZ file.

use geoff3d_io::copc::{
    check_cloud, check_wkt, read_copc, write_copc, CopcFile, CELLS, CHECK_CLOUDS,
};
use sha2::{Digest, Sha256};
use std::collections::HashMap;

fn write_check(dir: &std::path::Path, name: &str, n: usize, rgb: bool) -> std::path::PathBuf {
    let (points, colors) = check_cloud(n);
    let path = dir.join(name);
    write_copc(
        &path,
        &points,
        rgb.then_some(colors.as_slice()),
        &check_wkt(),
    )
    .unwrap();
    path
}

fn points_per_level(file: &CopcFile) -> Vec<usize> {
    let mut out = vec![];
    for node in &file.nodes {
        let l = node.key.level as usize;
        if out.len() <= l {
            out.resize(l + 1, 0);
        }
        out[l] += node.points.len();
    }
    out
}

/// laspy read these exact bytes (the fixture's SHA-256): COPC 1.0 with EPSG:32632, every node
/// fetched from the hierarchy's offsets decoded, the same points as a plain LAZ read, and a
/// spatial query that finds what it should. Regenerate with scripts/make_copc_laspy_fixture.py.
#[test]
fn laspy_reads_the_hierarchy_and_every_point() {
    let fixture: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/copc_laspy.json"
        ))
        .unwrap(),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    for (name, n, rgb) in CHECK_CLOUDS {
        let laspy = &fixture["files"][name];
        let path = write_check(dir.path(), name, n, rgb);
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(
            format!("{:x}", Sha256::digest(&bytes)),
            laspy["sha256"].as_str().unwrap(),
            "{name}: the writer's bytes changed; rerun scripts/make_copc_laspy_fixture.py"
        );
        assert_eq!(laspy["version"], "1.4");
        assert_eq!(laspy["point_format"], if rgb { 7 } else { 6 });
        assert_eq!(laspy["epsg"], 32632);
        assert_eq!(laspy["point_count"], n);
        assert_eq!(laspy["streamed_points"], n);
        assert_eq!(laspy["sequential_points"], n);
        assert_eq!(laspy["streamed_sums"], laspy["sequential_sums"]);
        assert_eq!(
            laspy["box_query_points"],
            laspy["box_points_in_sequential_read"]
        );
        // Our reader finds the hierarchy laspy found, node for node.
        let ours = read_copc(&path).unwrap();
        let mut entries: Vec<Vec<i64>> = laspy["hierarchy"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| [0, 1, 2, 3, 6].map(|i| e[i].as_i64().unwrap()).to_vec())
            .collect();
        entries.sort();
        let mut mine: Vec<Vec<i64>> = ours
            .nodes
            .iter()
            .map(|n| {
                let k = n.key;
                vec![k.level, k.x, k.y, k.z]
                    .into_iter()
                    .map(i64::from)
                    .chain([n.points.len() as i64])
                    .collect()
            })
            .collect();
        mine.sort();
        assert_eq!(entries, mine, "{name}: hierarchy");
        let levels: Vec<usize> = laspy["levels"]
            .as_array()
            .unwrap()
            .iter()
            .map(|l| l["points"].as_u64().unwrap() as usize)
            .take_while(|&p| p > 0)
            .collect();
        assert_eq!(levels, points_per_level(&ours), "{name}: points per level");
        let info = &laspy["copc_info"];
        assert_eq!(info["halfsize"].as_f64().unwrap(), ours.cube.halfsize);
        assert_eq!(info["spacing"].as_f64().unwrap(), ours.spacing);
    }
}

#[test]
fn every_point_once_at_the_millimetre_with_its_colour() {
    let dir = tempfile::tempdir().unwrap();
    let (points, colors) = check_cloud(80_000);
    let path = dir.path().join("c.copc.laz");
    let summary = write_copc(&path, &points, Some(&colors), &check_wkt()).unwrap();
    assert_eq!(summary.points, 80_000);
    assert_eq!(summary.bytes, std::fs::metadata(&path).unwrap().len());
    let file = read_copc(&path).unwrap();
    assert_eq!(file.point_count, 80_000);
    assert_eq!(file.point_format, 7);
    assert_eq!(file.wkt, check_wkt());
    assert_eq!(file.nodes.len(), summary.nodes);
    // Match every written point to a read one by its millimetre coordinates.
    let key = |p: &[f64; 3]| p.map(|v| (v * 1000.0).round() as i64);
    let mut wanted: HashMap<[i64; 3], Vec<[u16; 3]>> = HashMap::new();
    for (p, c) in points.iter().zip(&colors) {
        wanted
            .entry(key(p))
            .or_default()
            .push(c.map(|v| u16::from(v) * 257));
    }
    let mut read = 0;
    for node in &file.nodes {
        let size = 2.0 * file.cube.halfsize / f64::from(1u32 << node.key.level);
        let origin = [node.key.x, node.key.y, node.key.z];
        for (p, c) in node.points.iter().zip(node.colors.as_ref().unwrap()) {
            let list = wanted.get_mut(&key(p)).expect("a written point");
            let at = list.iter().position(|x| x == c).expect("its colour");
            list.swap_remove(at);
            read += 1;
            for k in 0..3 {
                let lo = file.cube.center[k] - file.cube.halfsize + f64::from(origin[k]) * size;
                assert!(
                    p[k] >= lo - 1e-6 && p[k] <= lo + size + 1e-6,
                    "point outside its node"
                );
            }
        }
    }
    assert_eq!(read, 80_000);
    // The root is an even subsample: it has a point in every cell of its 128³ grid that
    // holds any point (small leaves folded into it add more).
    let root = &file.nodes[0];
    assert_eq!(root.key.level, 0);
    let cell = file.cube.halfsize * 2.0 / CELLS as f64;
    assert_eq!(file.spacing, cell);
    let lo = file.cube.center.map(|c| c - file.cube.halfsize);
    // The writer's rule: the cell on the finest grid (2^21 per axis), then the level's bits.
    let finest = 2.0 * file.cube.halfsize / f64::from(1u32 << 21);
    let cell_of = |p: &[f64; 3]| -> [i64; 3] {
        std::array::from_fn(|k| {
            (((p[k] - lo[k]) / finest).floor() as i64).clamp(0, (1 << 21) - 1) >> 14
        })
    };
    let root_cells: std::collections::HashSet<_> = root.points.iter().map(cell_of).collect();
    let all_cells: std::collections::HashSet<_> = file
        .nodes
        .iter()
        .flat_map(|n| n.points.iter().map(cell_of))
        .collect();
    let missing = all_cells.difference(&root_cells).count();
    assert_eq!(
        missing, 0,
        "{missing} occupied root cells without a root point"
    );
    assert!(file.nodes.len() > 1, "a hierarchy, not one node");
}

#[test]
fn a_plain_laz_reader_reads_it_too() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_check(dir.path(), "p.copc.laz", 5_000, true);
    let mut reader = las::Reader::from_path(&path).unwrap();
    assert_eq!(reader.header().number_of_points(), 5_000);
    assert_eq!(reader.header().version(), las::Version::new(1, 4));
    assert!(reader.header().has_wkt_crs());
    let data = reader.read_all().unwrap();
    let points: Vec<las::Point> = data.points().map(|p| p.unwrap()).collect();
    assert_eq!(points.len(), 5_000);
    assert!(points
        .iter()
        .all(|p| p.color.is_some() && p.return_number == 1));
}

#[test]
fn the_same_bytes_whatever_the_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let write_with = |threads: usize| {
        let path = dir.path().join(format!("t{threads}.copc.laz"));
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| write_check(dir.path(), &format!("t{threads}.copc.laz"), 30_000, true));
        std::fs::read(path).unwrap()
    };
    assert_eq!(write_with(1), write_with(3));
}

#[test]
fn bad_clouds_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.copc.laz");
    let wkt = check_wkt();
    type Case = (Vec<[f64; 3]>, Option<Vec<[u8; 3]>>, &'static str);
    let cases: Vec<Case> = vec![
        (vec![], None, "no points"),
        (vec![[0.0, f64::NAN, 0.0]], None, "non-finite"),
        (
            vec![[0.0; 3]; 2],
            Some(vec![[1, 2, 3]]),
            "colors has 1 entries",
        ),
        (vec![[0.0; 3], [5e6, 0.0, 0.0]], None, "extent too large"),
    ];
    for (points, colors, why) in cases {
        let err = write_copc(&path, &points, colors.as_deref(), &wkt)
            .unwrap_err()
            .to_string();
        assert!(err.contains("bad.copc.laz") && err.contains(why), "{err}");
        assert!(!path.exists(), "nothing written for {why}");
    }
}
