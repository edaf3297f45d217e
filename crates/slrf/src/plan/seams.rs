//! Leaf adjacency and seam views (SPEC-SLRF §3).

use super::tree::Leaf;

/// Per-axis gap between two boxes `[xmin, ymin, xmax, ymax]` (0 where they overlap).
pub fn box_gap(a: &[f64; 4], b: &[f64; 4]) -> [f64; 2] {
    [
        (a[0] - b[2]).max(b[0] - a[2]).max(0.0),
        (a[1] - b[3]).max(b[1] - a[3]).max(0.0),
    ]
}

/// Area of the intersection of two boxes.
pub fn intersection_area(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    w * h
}

/// Leaves whose regions touch or overlap (gap ≤ margin on both axes; corners count), as
/// sorted index lists. A sweep along x keeps this near-linear for large surveys.
pub fn leaf_neighbours(leaves: &[Leaf], margin: f64) -> Vec<Vec<usize>> {
    let tol = margin + 1e-9;
    let mut by_xmin: Vec<usize> = (0..leaves.len()).collect();
    by_xmin.sort_by(|&a, &b| {
        leaves[a].region[0]
            .total_cmp(&leaves[b].region[0])
            .then(a.cmp(&b))
    });
    let mut out = vec![Vec::new(); leaves.len()];
    for (pos, &i) in by_xmin.iter().enumerate() {
        let ri = &leaves[i].region;
        for &j in &by_xmin[pos + 1..] {
            let rj = &leaves[j].region;
            if rj[0] > ri[2] + tol {
                break;
            }
            let g = box_gap(ri, rj);
            if g[0] <= tol && g[1] <= tol {
                out[i].push(j);
                out[j].push(i);
            }
        }
    }
    for n in &mut out {
        n.sort_unstable();
    }
    out
}

/// Seam views of every leaf: the core views of its neighbours ranked by intersection area of
/// their footprint (flight frame) with the leaf's region (descending), then gap distance
/// (ascending), then name; the first `max_views − |core|` are taken. Returned ascending by
/// view index.
pub fn seam_views(
    leaves: &[Leaf],
    neighbours: &[Vec<usize>],
    footprints: &[[f64; 4]],
    names: &[String],
    max_views: usize,
) -> Vec<Vec<usize>> {
    leaves
        .iter()
        .zip(neighbours)
        .map(|(leaf, nbrs)| {
            let budget = max_views.saturating_sub(leaf.members.len());
            if budget == 0 {
                return Vec::new();
            }
            let mut cands: Vec<(f64, f64, usize)> = nbrs
                .iter()
                .flat_map(|&n| leaves[n].members.iter().copied())
                .map(|v| {
                    let fp = &footprints[v];
                    let g = box_gap(fp, &leaf.region);
                    (
                        intersection_area(fp, &leaf.region),
                        (g[0] * g[0] + g[1] * g[1]).sqrt(),
                        v,
                    )
                })
                .collect();
            cands.sort_by(|a, b| {
                b.0.total_cmp(&a.0)
                    .then(a.1.total_cmp(&b.1))
                    .then_with(|| names[a.2].cmp(&names[b.2]))
                    .then(a.2.cmp(&b.2))
            });
            let mut seam: Vec<usize> = cands.into_iter().take(budget).map(|c| c.2).collect();
            seam.sort_unstable();
            seam
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_and_areas() {
        let a = [0.0, 0.0, 2.0, 2.0];
        assert_eq!(box_gap(&a, &[3.0, 1.0, 4.0, 5.0]), [1.0, 0.0]);
        assert_eq!(intersection_area(&a, &[1.0, 1.0, 4.0, 4.0]), 1.0);
        assert_eq!(intersection_area(&a, &[3.0, 3.0, 4.0, 4.0]), 0.0);
    }

    #[test]
    fn corner_touching_leaves_are_neighbours_and_seams_rank_by_area() {
        let leaf = |key: &str, r: [f64; 4], m: Vec<usize>| Leaf {
            key: key.into(),
            region: r,
            members: m,
        };
        let leaves = vec![
            leaf("00", [0.0, 0.0, 1.0, 1.0], vec![0]),
            leaf("01", [1.0, 1.0, 2.0, 2.0], vec![1, 2]),
            leaf("10", [5.0, 5.0, 6.0, 6.0], vec![3]),
        ];
        let n = leaf_neighbours(&leaves, 0.0);
        assert_eq!(n, vec![vec![1], vec![0], vec![]]);
        let names: Vec<String> = ["a", "b", "c", "d"].iter().map(|s| s.to_string()).collect();
        // View 2's footprint overlaps leaf 0 more than view 1's.
        let fps = [
            [0.0, 0.0, 1.0, 1.0],
            [0.9, 0.9, 1.5, 1.5],
            [0.5, 0.5, 1.5, 1.5],
            [5.0, 5.0, 6.0, 6.0],
        ];
        let seams = seam_views(&leaves, &n, &fps, &names, 2);
        assert_eq!(seams[0], vec![2]);
        assert_eq!(seams[1], Vec::<usize>::new(), "leaf 1 is full");
    }
}
