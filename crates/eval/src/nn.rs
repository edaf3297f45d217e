//! Exact nearest-neighbour search over a fixed point set (a k-d tree from `kiddo`), with the
//! queries of a whole cloud spread over the rayon pool.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

/// A k-d tree over a point set; answers exact 3-D nearest-neighbour queries.
pub struct NnIndex {
    tree: ImmutableKdTree<f64, 3>,
    points: Vec<[f64; 3]>,
}

impl NnIndex {
    /// Build the index. `None` for an empty set or when a coordinate is not finite (a k-d tree
    /// cannot order NaN; callers drop such points first and say so).
    pub fn new(points: &[[f64; 3]]) -> Option<NnIndex> {
        if points.is_empty()
            || points.len() > u32::MAX as usize
            || !points.iter().flatten().all(|c| c.is_finite())
        {
            return None;
        }
        let tree = ImmutableKdTree::new_from_slice(points).ok()?;
        Some(NnIndex {
            tree,
            points: points.to_vec(),
        })
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    pub fn point(&self, i: usize) -> [f64; 3] {
        self.points[i]
    }

    /// Index of and Euclidean distance to the nearest indexed point.
    pub fn nearest(&self, q: &[f64; 3]) -> (usize, f64) {
        let nn = self
            .tree
            .query(q)
            .nearest_one::<SquaredEuclidean<f64>>()
            .execute();
        (nn.item as usize, nn.distance.sqrt())
    }

    /// Nearest-neighbour distance of every query point, in query order (parallel).
    pub fn distances(&self, queries: &[[f64; 3]]) -> Vec<f64> {
        map_in_spatial_order(queries, |p| self.nearest(p).1)
    }

    /// Nearest indexed point of every query point, in query order (parallel).
    pub fn nearest_all(&self, queries: &[[f64; 3]]) -> Vec<(usize, f64)> {
        map_in_spatial_order(queries, |p| self.nearest(p))
    }
}

/// Bits per axis of the Morton key that orders the queries.
const MORTON_BITS: u32 = 10;

/// Spread the low 10 bits of `v` to every third bit.
fn spread_bits(v: u32) -> u64 {
    let mut x = (v & 0x3ff) as u64;
    x = (x | (x << 16)) & 0x0300_00ff;
    x = (x | (x << 8)) & 0x0300_f00f;
    x = (x | (x << 4)) & 0x030c_30c3;
    (x | (x << 2)) & 0x0924_9249
}

/// `f` of every query, returned in query order but evaluated in Morton (Z-curve) order over the
/// queries' bounding box: consecutive queries then walk the same branches of the tree and hit
/// the cache, which matters for clouds stored in random order. The results do not depend on
/// the order (each query is independent).
fn map_in_spatial_order<T, F>(queries: &[[f64; 3]], f: F) -> Vec<T>
where
    T: Send + Copy + Default,
    F: Fn(&[f64; 3]) -> T + Sync,
{
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in queries {
        for k in 0..3 {
            if p[k].is_finite() {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
    }
    let cells = ((1u32 << MORTON_BITS) - 1) as f64;
    let scale: Vec<f64> = (0..3)
        .map(|k| {
            let span = hi[k] - lo[k];
            if span > 0.0 {
                cells / span
            } else {
                0.0
            }
        })
        .collect();
    let mut order: Vec<(u64, usize)> = queries
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            // NaN and out-of-range values saturate in the cast; they only affect the order.
            let key = (0..3).fold(0u64, |acc, k| {
                acc | spread_bits(((p[k] - lo[k]) * scale[k]) as u32) << k
            });
            (key, i)
        })
        .collect();
    order.par_sort_unstable();
    let sorted: Vec<T> = order.par_iter().map(|&(_, i)| f(&queries[i])).collect();
    let mut out = vec![T::default(); queries.len()];
    for (&(_, i), v) in order.iter().zip(sorted) {
        out[i] = v;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use geoff3d_core::rng::{rng_for, Stage};
    use rand::Rng as _;

    fn brute(points: &[[f64; 3]], q: &[f64; 3]) -> f64 {
        points
            .iter()
            .map(|p| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt())
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn agrees_with_brute_force_including_duplicates() {
        let mut rng = rng_for(3, Stage::Other(0), 0);
        let mut points: Vec<[f64; 3]> = (0..3000)
            .map(|_| {
                [
                    rng.gen_range(-50.0..50.0),
                    rng.gen_range(-50.0..50.0),
                    rng.gen_range(0.0..2.0),
                ]
            })
            .collect();
        // Many identical points and a flat layer (one axis constant) stress the tree's splits.
        points.extend(std::iter::repeat_n([1.0, 1.0, 1.0], 500));
        points.extend((0..500).map(|i| [i as f64 * 0.01, 3.0, 0.0]));
        let index = NnIndex::new(&points).unwrap();
        let queries: Vec<[f64; 3]> = (0..500)
            .map(|_| {
                [
                    rng.gen_range(-60.0..60.0),
                    rng.gen_range(-60.0..60.0),
                    rng.gen_range(-5.0..5.0),
                ]
            })
            .collect();
        let d = index.distances(&queries);
        for (q, d) in queries.iter().zip(&d) {
            assert!((d - brute(&points, q)).abs() < 1e-9);
        }
        let (i, dist) = index.nearest(&[1.0, 1.0, 1.0]);
        assert_eq!(dist, 0.0);
        assert_eq!(index.point(i), [1.0, 1.0, 1.0]);
    }

    #[test]
    fn morton_bits_interleave() {
        assert_eq!(spread_bits(0), 0);
        assert_eq!(spread_bits(0b11), 0b1001);
        assert_eq!(spread_bits(0b101), 0b1_000_001);
        assert_eq!(spread_bits(0x3ff), 0x0924_9249);
        // Bits above the tenth are ignored.
        assert_eq!(spread_bits(0x7ff), 0x0924_9249);
    }

    #[test]
    fn results_come_back_in_query_order_with_nan_queries() {
        let points = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]];
        let index = NnIndex::new(&points).unwrap();
        let queries = [
            [9.0, 0.0, 0.0],
            [f64::NAN, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [10.0, 0.0, 2.0],
        ];
        let near = index.nearest_all(&queries);
        assert_eq!((near[0].0, near[2].0, near[3].0), (1, 0, 1));
        assert_eq!((near[0].1, near[2].1, near[3].1), (1.0, 1.0, 2.0));
        assert_eq!(index.distances(&queries[..1]), vec![1.0]);
        assert!(index.distances(&[]).is_empty());
    }

    #[test]
    fn refuses_empty_and_non_finite_sets() {
        assert!(NnIndex::new(&[]).is_none());
        assert!(NnIndex::new(&[[0.0, f64::NAN, 0.0]]).is_none());
        assert_eq!(
            NnIndex::new(&[[0.0, 0.0, 0.0]])
                .unwrap()
                .distances(&[[3.0, 4.0, 0.0]]),
            vec![5.0]
        );
    }
}
