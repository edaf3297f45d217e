//! A LAZ file put together from parts coded apart, read by LASzip (the recorded oracle) and by
//! the `las` crate.

use geoff3d_io::copc::check_cloud;
use geoff3d_io::las::{read_las, LAS_SCALE};
use geoff3d_io::laz_parts::{
    write_check_file, write_laz, CHECK_FILES, CHECK_OFFSETS, CHECK_SEGMENTS,
};
use sha2::{Digest, Sha256};

/// The stored integers of the check cloud: what a decoder must give back.
fn stored(p: &[f64; 3]) -> [i64; 3] {
    std::array::from_fn(|k| ((p[k] - CHECK_OFFSETS[k]) / LAS_SCALE).round() as i64)
}

/// LASzip read these exact bytes (the fixture's SHA-256): LAS 1.4 point format 7 or 6 with
/// EPSG:32632, every point, the stored integers and colours of the points coded. Regenerate
/// with scripts/make_laz_parts_fixture.py.
#[test]
fn laszip_reads_every_point_of_a_file_put_together_from_parts() {
    let fixture: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/laz_parts_laszip.json"
        ))
        .unwrap(),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let n: usize = CHECK_SEGMENTS.iter().sum();
    let (points, colors) = check_cloud(n);
    for (name, rgb) in CHECK_FILES {
        let laszip = &fixture["files"][name];
        let path = write_check_file(dir.path(), name, rgb).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(
            format!("{:x}", Sha256::digest(&bytes)),
            laszip["sha256"].as_str().unwrap(),
            "{name}: the writer's bytes changed; rerun scripts/make_laz_parts_fixture.py"
        );
        assert_eq!(laszip["version"], "1.4");
        assert_eq!(laszip["point_format"], if rgb { 7 } else { 6 });
        assert_eq!(laszip["epsg"], 32632);
        assert_eq!(laszip["point_count"], n);
        assert_eq!(laszip["decoded_points"], n);
        assert_eq!(laszip["offsets"], serde_json::json!(CHECK_OFFSETS));
        assert_eq!(laszip["returns"], serde_json::json!([[1, 1]]));
        // The stored integers and colours LASzip decoded are the ones coded, in order.
        let q: Vec<[i64; 3]> = points.iter().map(stored).collect();
        let mut want = serde_json::Map::new();
        for (k, axis) in ["X", "Y", "Z"].iter().enumerate() {
            want.insert(axis.to_string(), q.iter().map(|s| s[k]).sum::<i64>().into());
        }
        let wide = |c: u8| i64::from(c) * 257;
        if rgb {
            for (k, band) in ["red", "green", "blue"].iter().enumerate() {
                want.insert(
                    band.to_string(),
                    colors.iter().map(|c| wide(c[k])).sum::<i64>().into(),
                );
            }
        }
        assert_eq!(laszip["sums"], serde_json::Value::Object(want), "{name}");
        let rec = |i: usize| {
            let mut r = q[i].to_vec();
            if rgb {
                r.extend(colors[i].map(wide));
            }
            serde_json::json!(r)
        };
        assert_eq!(laszip["first"], rec(0), "{name}");
        assert_eq!(laszip["last"], rec(n - 1), "{name}");
        for k in 0..3 {
            let lo = q.iter().map(|s| s[k]).min().unwrap() as f64 * LAS_SCALE + CHECK_OFFSETS[k];
            let hi = q.iter().map(|s| s[k]).max().unwrap() as f64 * LAS_SCALE + CHECK_OFFSETS[k];
            assert!(
                (laszip["mins"][k].as_f64().unwrap() - lo).abs() < 1e-6,
                "{name}"
            );
            assert!(
                (laszip["maxs"][k].as_f64().unwrap() - hi).abs() < 1e-6,
                "{name}"
            );
        }
        // The same bytes as the whole cloud coded at once; the `las` crate reads it too.
        let whole = dir.path().join(format!("whole_{name}"));
        let c = rgb.then_some(colors.as_slice());
        let wkt = geoff3d_io::copc::check_wkt();
        write_laz(&whole, &points, c, CHECK_OFFSETS, &CHECK_SEGMENTS, &wkt).unwrap();
        assert!(std::fs::read(&whole).unwrap() == bytes, "{name}");
        let back = read_las(&path).unwrap();
        assert_eq!(back.len(), n);
        assert_eq!(back.colors.is_some(), rgb);
    }
}
