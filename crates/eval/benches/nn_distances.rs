//! 1M × 1M nearest-neighbour distances (tree build + parallel queries), the core cost of the
//! point metrics. `scripts/eval_bench.py` runs it side by side with Open3D on the same clouds:
//! it sets GEOFF3D_BENCH_PRED / GEOFF3D_BENCH_GT to PLY files; without them the clouds are
//! generated here (seeded terrain).

use criterion::{criterion_group, criterion_main, Criterion};
use geoff3d_core::rng::{rng_for, Stage};
use geoff3d_eval::nn::NnIndex;
use rand::Rng as _;

fn terrain(n: usize, stream: u64) -> Vec<[f64; 3]> {
    let mut rng = rng_for(7, Stage::Other(99), stream);
    (0..n)
        .map(|_| {
            let (x, y): (f64, f64) = (rng.gen_range(-500.0..500.0), rng.gen_range(-500.0..500.0));
            [x, y, 10.0 * (x / 40.0).sin() * (y / 60.0).cos()]
        })
        .collect()
}

fn cloud(var: &str, stream: u64) -> Vec<[f64; 3]> {
    match std::env::var(var) {
        Ok(path) => {
            geoff3d_io::ply::read_ply(std::path::Path::new(&path))
                .expect("benchmark cloud")
                .points
        }
        Err(_) => terrain(1_000_000, stream),
    }
}

fn bench(c: &mut Criterion) {
    let pred = cloud("GEOFF3D_BENCH_PRED", 0);
    let gt = cloud("GEOFF3D_BENCH_GT", 1);
    let mut group = c.benchmark_group("nn_distances");
    group.sample_size(10);
    group.bench_function(format!("{}x{}", pred.len(), gt.len()), |b| {
        b.iter(|| {
            let index = NnIndex::new(&gt).expect("finite cloud");
            let d = index.distances(&pred);
            std::hint::black_box(d)
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
