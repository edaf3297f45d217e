//! The whole evaluation of a 300k-point prediction against a 300k-point GT with
//! `--align paper` (read both PLY files, ICP, sub-sampling, all point metrics): what
//! `geoff3d eval --pred-points --gt-points` does, without the process start.

use criterion::{criterion_group, criterion_main, Criterion};
use geoff3d_core::rng::{rng_for, Stage};
use geoff3d_eval::evaluate::{evaluate, EvalInput, EvalOptions};
use geoff3d_io::ply::{read_ply, write_ply, CoordPrecision, PointCloud};
use rand::Rng as _;

fn terrain(n: usize, stream: u64, scale: f64, shift: [f64; 3]) -> Vec<[f64; 3]> {
    let mut rng = rng_for(7, Stage::Other(98), stream);
    (0..n)
        .map(|_| {
            let (x, y): (f64, f64) = (rng.gen_range(-300.0..300.0), rng.gen_range(-300.0..300.0));
            let z = 10.0 * (x / 40.0).sin() * (y / 60.0).cos();
            [
                x * scale + shift[0],
                y * scale + shift[1],
                z * scale + shift[2],
            ]
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("temp dir");
    let pred_path = dir.path().join("pred.ply");
    let gt_path = dir.path().join("gt.ply");
    let pred = PointCloud::from_points(terrain(300_000, 0, 1.01, [1.0, -2.0, 0.5]));
    write_ply(&pred_path, &pred, CoordPrecision::Float).expect("write");
    write_ply(
        &gt_path,
        &PointCloud::from_points(terrain(300_000, 1, 1.0, [0.0; 3])),
        CoordPrecision::Float,
    )
    .expect("write");
    let mut group = c.benchmark_group("eval_pipeline");
    group.sample_size(10);
    group.bench_function("300k_vs_300k_align_paper", |b| {
        b.iter(|| {
            let input = EvalInput {
                pred_points: read_ply(&pred_path).expect("read").points,
                gt_points: read_ply(&gt_path).expect("read").points,
                ..Default::default()
            };
            std::hint::black_box(evaluate(input, &EvalOptions::default()).expect("evaluate"))
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
