//! Exact nearest-neighbour search over a fixed point set (a k-d tree from `kiddo`), with the
//! queries of a whole cloud spread over the rayon pool.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

/// A k-d tree over a point set; answers exact 3-D nearest-neighbour queries.
pub struct NnIndex {
    tree: ImmutableKdTree<f64, 3>,
    points: Vec<[f64; 3]>,
}

/// Queries per rayon task: large enough to amortise scheduling, small enough to balance.
const CHUNK: usize = 4096;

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
        let mut out = vec![0.0; queries.len()];
        out.par_chunks_mut(CHUNK)
            .zip(queries.par_chunks(CHUNK))
            .for_each(|(o, q)| {
                for (d, p) in o.iter_mut().zip(q) {
                    *d = self.nearest(p).1;
                }
            });
        out
    }

    /// Nearest indexed point of every query point, in query order (parallel).
    pub fn nearest_all(&self, queries: &[[f64; 3]]) -> Vec<(usize, f64)> {
        let mut out = vec![(0usize, 0.0f64); queries.len()];
        out.par_chunks_mut(CHUNK)
            .zip(queries.par_chunks(CHUNK))
            .for_each(|(o, q)| {
                for (d, p) in o.iter_mut().zip(q) {
                    *d = self.nearest(p);
                }
            });
        out
    }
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
