//! Seam errors between adjacent chunks: how far apart two chunks put the same views.
//!
//! For an edge (a, b), each side contributes its own (confidence-masked, post-aligned) points
//! of the views both chunks predicted; S_3D is the mean of the two directed median
//! nearest-neighbour distances and S_z the same with |Δz| to the 3-D nearest neighbour.

use crate::nn::NnIndex;
use crate::sample::{sample_indices, stream};
use geoff3d_core::stats;

/// At most this many points per side of an edge.
pub const SEAM_MAX_POINTS: usize = 20_000;

/// One adjacent chunk pair: for each side, one point list per shared view (same view order on
/// both sides is not required).
#[derive(Clone, Debug, Default)]
pub struct SeamEdge {
    pub chunk_a: usize,
    pub chunk_b: usize,
    pub side_a: Vec<Vec<[f64; 3]>>,
    pub side_b: Vec<Vec<[f64; 3]>>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EdgeSeam {
    pub chunk_a: usize,
    pub chunk_b: usize,
    /// NaN when a side has no point.
    pub seam_3d: f64,
    pub seam_z: f64,
}

#[derive(Clone, Debug, PartialEq)]
pub struct SeamReport {
    pub edges: Vec<EdgeSeam>,
    /// Unweighted mean over edges with finite values; NaN when there is none.
    pub seam_3d: f64,
    pub seam_z: f64,
}

/// Up to ⌈max/#views⌉ points per view, at most `max` in all, seeded per (edge, side, view).
fn side_sample(
    views: &[Vec<[f64; 3]>],
    max: usize,
    seed: u64,
    edge: usize,
    side: u64,
) -> Vec<[f64; 3]> {
    let valid: Vec<&Vec<[f64; 3]>> = views.iter().filter(|v| !v.is_empty()).collect();
    if valid.is_empty() {
        return Vec::new();
    }
    let per_view = max.div_ceil(valid.len());
    let mut out = Vec::new();
    for (k, v) in valid.iter().enumerate() {
        let s = stream::SEAM_BASE + 7919 * (edge as u64 + 1) + 2 * (k as u64) * 1_000_003 + side;
        out.extend(
            sample_indices(v.len(), per_view, seed, s)
                .into_iter()
                .map(|i| v[i]),
        );
    }
    if out.len() > max {
        let keep = sample_indices(
            out.len(),
            max,
            seed,
            stream::SEAM_BASE + 7919 * (edge as u64 + 1) + side,
        );
        out = keep.into_iter().map(|i| out[i]).collect();
    }
    out.retain(|p| p.iter().all(|c| c.is_finite()));
    out
}

/// Directed medians from `from` to `to`: (median 3-D NN distance, median |Δz| to that NN).
fn directed(from: &[[f64; 3]], to: &NnIndex) -> (f64, f64) {
    let nn = to.nearest_all(from);
    let d: Vec<f64> = nn.iter().map(|(_, d)| *d).collect();
    let dz: Vec<f64> = nn
        .iter()
        .zip(from)
        .map(|((j, _), p)| (p[2] - to.point(*j)[2]).abs())
        .collect();
    (
        stats::median(&d).unwrap_or(f64::NAN),
        stats::median(&dz).unwrap_or(f64::NAN),
    )
}

pub fn seam_errors(edges: &[SeamEdge], seed: u64) -> SeamReport {
    let per_edge: Vec<EdgeSeam> = edges
        .iter()
        .enumerate()
        .map(|(e, edge)| {
            let a = side_sample(&edge.side_a, SEAM_MAX_POINTS, seed, e, 0);
            let b = side_sample(&edge.side_b, SEAM_MAX_POINTS, seed, e, 1);
            let (seam_3d, seam_z) = match (NnIndex::new(&a), NnIndex::new(&b)) {
                (Some(ia), Some(ib)) => {
                    let (m_ab, z_ab) = directed(&a, &ib);
                    let (m_ba, z_ba) = directed(&b, &ia);
                    (0.5 * (m_ab + m_ba), 0.5 * (z_ab + z_ba))
                }
                _ => (f64::NAN, f64::NAN),
            };
            EdgeSeam {
                chunk_a: edge.chunk_a,
                chunk_b: edge.chunk_b,
                seam_3d,
                seam_z,
            }
        })
        .collect();
    let s3: Vec<f64> = per_edge.iter().map(|e| e.seam_3d).collect();
    let sz: Vec<f64> = per_edge.iter().map(|e| e.seam_z).collect();
    SeamReport {
        seam_3d: stats::mean(&s3).unwrap_or(f64::NAN),
        seam_z: stats::mean(&sz).unwrap_or(f64::NAN),
        edges: per_edge,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(dx: f64, dz: f64) -> Vec<[f64; 3]> {
        (0..2500)
            .map(|i| [(i % 50) as f64 * 0.1 + dx, (i / 50) as f64 * 0.1, dz])
            .collect()
    }

    #[test]
    fn vertical_offset_shows_in_both_and_empty_edges_are_skipped() {
        let edges = vec![
            SeamEdge {
                chunk_a: 0,
                chunk_b: 1,
                side_a: vec![grid(0.0, 0.0)],
                side_b: vec![grid(0.0, 0.3)],
            },
            SeamEdge {
                chunk_a: 1,
                chunk_b: 2,
                side_a: vec![grid(0.0, 0.0), Vec::new()],
                side_b: vec![grid(0.0, 0.1)],
            },
            SeamEdge {
                chunk_a: 2,
                chunk_b: 3,
                side_a: vec![],
                side_b: vec![grid(0.0, 0.0)],
            },
        ];
        let r = seam_errors(&edges, 0);
        assert!(
            (r.edges[0].seam_3d - 0.3).abs() < 1e-12 && (r.edges[0].seam_z - 0.3).abs() < 1e-12
        );
        assert!((r.edges[1].seam_z - 0.1).abs() < 1e-12);
        assert!(r.edges[2].seam_3d.is_nan());
        assert!((r.seam_3d - 0.2).abs() < 1e-12 && (r.seam_z - 0.2).abs() < 1e-12);
        // A horizontal half-spacing shift: 3-D error 0.05, vertical error 0.
        let shifted = [SeamEdge {
            chunk_a: 0,
            chunk_b: 1,
            side_a: vec![grid(0.0, 0.0)],
            side_b: vec![grid(0.05, 0.0)],
        }];
        let r = seam_errors(&shifted, 0);
        assert!((r.seam_3d - 0.05).abs() < 1e-9 && r.seam_z == 0.0, "{r:?}");
    }

    #[test]
    fn sides_are_capped() {
        let big: Vec<[f64; 3]> = (0..30_000).map(|i| [i as f64, 0.0, 0.0]).collect();
        assert_eq!(
            side_sample(&[big.clone(), big], SEAM_MAX_POINTS, 1, 0, 0).len(),
            SEAM_MAX_POINTS
        );
    }
}
