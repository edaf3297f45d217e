//! A COPC file written in parts from bucketed bands and put together is the file written
//! from the whole cloud at once, byte for byte; what cannot be put together is refused.

use geoff3d_io::copc::{
    assemble_copc, check_cloud, check_wkt, gather_columns, plan_columns, read_part, write_bucketed,
    write_copc, write_part, BucketFile, CopcFrame,
};
use std::path::Path;

fn extent(points: &[[f64; 3]]) -> [[f64; 3]; 2] {
    let mut e = [[f64::INFINITY; 3], [f64::NEG_INFINITY; 3]];
    for p in points {
        for k in 0..3 {
            e[0][k] = e[0][k].min(p[k]);
            e[1][k] = e[1][k].max(p[k]);
        }
    }
    e
}

/// The cloud cut into `bands` runs of consecutive points, each bucketed into its own file.
fn bucketed_bands(
    dir: &Path,
    points: &[[f64; 3]],
    colors: Option<&[[u8; 3]]>,
    bands: usize,
    edge: f64,
) -> Vec<BucketFile> {
    let per = points.len().div_ceil(bands);
    (0..bands)
        .map(|b| {
            let range = (b * per).min(points.len())..((b + 1) * per).min(points.len());
            let path = dir.join(format!("band_{b}.buckets"));
            write_bucketed(
                &path,
                &points[range.clone()],
                colors.map(|c| &c[range]),
                edge,
            )
            .unwrap();
            BucketFile::open(&path).unwrap()
        })
        .collect()
}

/// Writes the parts of the cloud held by `sources` and puts them together at `out`.
fn assemble_in_parts(
    dir: &Path,
    frame: &CopcFrame,
    parts: usize,
    sources: &[BucketFile],
    out: &Path,
) -> Vec<geoff3d_io::copc::PartFile> {
    let split = frame.split_level(parts);
    let plan = plan_columns(frame, split, parts, sources);
    assert_eq!(plan.len(), parts);
    let files: Vec<_> = plan
        .iter()
        .enumerate()
        .map(|(k, columns)| {
            let path = dir.join(format!("copc_{k}.part"));
            let gathered = gather_columns(frame, split, columns, sources).unwrap();
            let index = write_part(&path, 7, frame, split, gathered.points()).unwrap();
            let read = read_part(&path, 7).unwrap();
            assert_eq!(read.index, index);
            read
        })
        .collect();
    assemble_copc(out, frame, &check_wkt(), &files).unwrap();
    files
}

#[test]
fn parts_put_together_are_the_file_written_at_once() {
    let dir = tempfile::tempdir().unwrap();
    for (n, with_colors) in [(150_000, true), (60_001, false)] {
        let (points, colors) = check_cloud(n);
        let colors = with_colors.then_some(&colors[..]);
        let whole = dir.path().join("whole.copc.laz");
        let summary = write_copc(&whole, &points, colors, &check_wkt()).unwrap();
        let expected = std::fs::read(&whole).unwrap();
        let frame = CopcFrame::new(&whole, extent(&points), n as u64, with_colors).unwrap();
        for (bands, parts, edge) in [(1, 1, 50.0), (3, 2, 8.0), (4, 5, 32.0), (2, 17, 5.0)] {
            let sources = bucketed_bands(dir.path(), &points, colors, bands, edge);
            let out = dir.path().join("parts.copc.laz");
            let files = assemble_in_parts(dir.path(), &frame, parts, &sources, &out);
            assert!(
                std::fs::read(&out).unwrap() == expected,
                "{n} points, {bands} bands, {parts} parts of level {}: other bytes",
                frame.split_level(parts)
            );
            if parts > 1 {
                // The split is below the root and some subtree roots fold into the nodes above.
                assert!(frame.split_level(parts) >= 1);
                let top: usize = files.iter().map(|f| f.index.top.len()).sum();
                assert!(top > 0, "no node above the split");
            }
        }
        if with_colors {
            let spilled: usize = {
                let sources = bucketed_bands(dir.path(), &points, colors, 2, 8.0);
                let out = dir.path().join("p.copc.laz");
                let files = assemble_in_parts(dir.path(), &frame, 17, &sources, &out);
                files.iter().map(|f| f.index.spilled.len()).sum()
            };
            assert!(
                spilled > 0,
                "the check cloud should leave small subtree roots"
            );
            assert!(summary.nodes > 1);
        }
    }
}

#[test]
fn parts_that_do_not_make_the_cloud_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (points, colors) = check_cloud(40_000);
    let whole = dir.path().join("whole.copc.laz");
    let frame = CopcFrame::new(&whole, extent(&points), points.len() as u64, true).unwrap();
    let sources = bucketed_bands(dir.path(), &points, Some(&colors), 2, 10.0);
    let out = dir.path().join("parts.copc.laz");
    let files = assemble_in_parts(dir.path(), &frame, 3, &sources, &out);
    let err = |files: &[geoff3d_io::copc::PartFile]| {
        assemble_copc(
            &dir.path().join("bad.copc.laz"),
            &frame,
            &check_wkt(),
            files,
        )
        .unwrap_err()
        .to_string()
    };
    assert!(err(&files[..2]).contains("hold"), "{}", err(&files[..2]));
    let twice = [files.clone(), files[..1].to_vec()].concat();
    assert!(err(&twice).contains("in two parts"), "{}", err(&twice));
    assert!(!dir.path().join("bad.copc.laz").exists());
    // Another key, a cut file, something else.
    let e = read_part(&files[0].path, 8).unwrap_err().to_string();
    assert!(e.contains("made for other points"), "{e}");
    let bytes = std::fs::read(&files[0].path).unwrap();
    std::fs::write(&files[0].path, &bytes[..bytes.len() - 3]).unwrap();
    assert!(read_part(&files[0].path, 7).is_err());
    std::fs::write(&files[0].path, b"not a part at all, just words").unwrap();
    let e = read_part(&files[0].path, 7).unwrap_err().to_string();
    assert!(
        e.contains("copc_0.part") && e.contains("not a COPC part"),
        "{e}"
    );
}

#[test]
fn buckets_give_every_point_of_an_area_once() {
    let dir = tempfile::tempdir().unwrap();
    let (points, colors) = check_cloud(20_000);
    let path = dir.path().join("b.buckets");
    write_bucketed(&path, &points, Some(&colors), 7.5).unwrap();
    let file = BucketFile::open(&path).unwrap();
    assert_eq!(file.points, points.len() as u64);
    assert_eq!(file.bucket_counts().map(|(_, c)| c).sum::<u64>(), 20_000);
    let all = file
        .points_in(&[[[f64::NEG_INFINITY, f64::INFINITY]; 2]])
        .unwrap();
    let mut seen = vec![false; points.len()];
    for p in &all {
        assert!(!seen[p.local as usize]);
        seen[p.local as usize] = true;
        assert_eq!(p.xyz, points[p.local as usize]);
        assert_eq!(p.rgb, colors[p.local as usize]);
    }
    assert!(seen.iter().all(|&s| s));
    // A pass over every point gives them in file order.
    let mut passed = Vec::new();
    file.for_each_point(|p| passed.push(*p)).unwrap();
    assert!(passed.iter().eq(all.iter().map(|p| &p.xyz)));
    let (x0, y0) = (points[0][0] - 10.0, points[0][1] - 10.0);
    let area = [[x0, x0 + 20.0], [y0, y0 + 20.0]];
    let some = file.points_in(&[area]).unwrap();
    let inside = |p: &[f64; 3]| p[0] >= x0 && p[0] <= x0 + 20.0 && p[1] >= y0 && p[1] <= y0 + 20.0;
    let expected = points.iter().filter(|p| inside(p)).count();
    assert_eq!(some.iter().filter(|p| inside(&p.xyz)).count(), expected);
    assert!(
        some.len() < all.len() / 4,
        "{} of {}",
        some.len(),
        all.len()
    );
    // A damaged file names itself.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 31]).unwrap();
    let e = BucketFile::open(&path).unwrap_err().to_string();
    assert!(e.contains("b.buckets") && e.contains("length"), "{e}");
}
