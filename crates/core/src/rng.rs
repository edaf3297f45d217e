//! Seeded randomness. Every random choice in geoff3d draws from a generator derived from
//! (run seed, stage, index), so that same inputs and seed give byte-identical outputs whatever
//! the thread count or processing order.

use rand::SeedableRng;
pub use rand_chacha::ChaCha8Rng as Rng;

/// Stages that draw random numbers; each gets its own stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Stage {
    Perturb,
    Predictor,
    LeafAlign,
    EdgeAlign,
    GlobalAlign,
    Fusion,
    EvalSample,
    Synth,
    Other(u32),
}

impl Stage {
    fn code(self) -> u64 {
        match self {
            Stage::Perturb => 1,
            Stage::Predictor => 2,
            Stage::LeafAlign => 3,
            Stage::EdgeAlign => 4,
            Stage::GlobalAlign => 5,
            Stage::Fusion => 6,
            Stage::EvalSample => 7,
            Stage::Synth => 8,
            Stage::Other(x) => 1000 + x as u64,
        }
    }
}

/// SplitMix64 finaliser: a well-mixed 64-bit hash of a 64-bit input.
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The 64-bit seed of stream (seed, stage, index).
pub fn derive_seed(seed: u64, stage: Stage, index: u64) -> u64 {
    splitmix64(splitmix64(splitmix64(seed) ^ stage.code()) ^ index)
}

/// A generator for stream (seed, stage, index).
pub fn rng_for(seed: u64, stage: Stage, index: u64) -> Rng {
    Rng::seed_from_u64(derive_seed(seed, stage, index))
}

/// Standard normal sample (Box–Muller; avoids a distribution crate for one function and keeps
/// the stream layout under our control).
pub fn normal(rng: &mut Rng) -> f64 {
    use rand::Rng as _;
    let u1: f64 = rng.gen::<f64>().max(f64::MIN_POSITIVE);
    let u2: f64 = rng.gen::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The slots of [`choose_sorted`]'s permutation that differ from the identity.
type Permuted = std::collections::HashMap<
    usize,
    usize,
    std::hash::BuildHasherDefault<crate::hash::IntegerHasher>,
>;

/// At most `max` distinct indices of `0..n` drawn uniformly from `rng`, sorted; all of `0..n`
/// when `n ≤ max` (no draw is made then).
pub fn choose_sorted(rng: &mut Rng, n: usize, max: usize) -> Vec<usize> {
    use rand::Rng as _;
    if n <= max {
        return (0..n).collect();
    }
    // Partial Fisher–Yates: the first `max` slots end up a uniform sample. The permutation is
    // kept sparse (only the slots a swap touched differ from the identity), so a sample of a
    // large cloud costs memory for the sample, not for all `n` indices.
    let mut moved = Permuted::with_capacity_and_hasher(2 * max, Default::default());
    let at = |moved: &Permuted, k: usize| moved.get(&k).copied().unwrap_or(k);
    for i in 0..max {
        let j = rng.gen_range(i..n);
        let (vi, vj) = (at(&moved, i), at(&moved, j));
        moved.insert(i, vj);
        moved.insert(j, vi);
    }
    let mut idx: Vec<usize> = (0..max).map(|i| at(&moved, i)).collect();
    idx.sort_unstable();
    idx
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng as _;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4)
            .map(|_| 0)
            .scan(rng_for(7, Stage::Predictor, 3), |r, _: u64| Some(r.gen()))
            .collect();
        let b: Vec<u64> = (0..4)
            .map(|_| 0)
            .scan(rng_for(7, Stage::Predictor, 3), |r, _: u64| Some(r.gen()))
            .collect();
        assert_eq!(a, b);
        let c: u64 = rng_for(7, Stage::Predictor, 4).gen();
        let d: u64 = rng_for(7, Stage::Fusion, 3).gen();
        assert_ne!(a[0], c);
        assert_ne!(a[0], d);
    }

    #[test]
    fn the_sparse_shuffle_draws_the_dense_ones_sample() {
        // The partial Fisher–Yates over every index, written out, is the oracle.
        for (n, max, seed) in [
            (10, 3, 1),
            (1_000, 999, 2),
            (50_000, 700, 3),
            (7, 7, 4),
            (5, 0, 5),
        ] {
            let mut r = rng_for(seed, Stage::Fusion, 1);
            let mut dense: Vec<usize> = (0..n).collect();
            if n > max {
                for i in 0..max {
                    let j = r.gen_range(i..n);
                    dense.swap(i, j);
                }
                dense.truncate(max);
            }
            dense.sort_unstable();
            let sparse = choose_sorted(&mut rng_for(seed, Stage::Fusion, 1), n, max);
            assert_eq!(sparse, dense, "n {n} max {max}");
        }
    }

    #[test]
    fn normal_has_unit_variance() {
        let mut r = rng_for(1, Stage::Other(0), 0);
        let xs: Vec<f64> = (0..20_000).map(|_| normal(&mut r)).collect();
        let m = xs.iter().sum::<f64>() / xs.len() as f64;
        let v = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / xs.len() as f64;
        assert!(m.abs() < 0.03 && (v - 1.0).abs() < 0.05);
    }
}
