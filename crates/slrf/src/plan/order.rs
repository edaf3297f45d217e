//! Chunk adjacency and the centre-out breadth-first processing order (SPEC-SLRF §4).

use geoff3d_core::Vec3;
use std::collections::{BTreeMap, VecDeque};

/// Chunk graph: edge (i, j) when the chunks share a view (core or seam) or are tree siblings;
/// a chunk left without an edge is linked to the chunk with the nearest centre. Neighbour
/// lists are sorted by (centre distance, index).
pub fn chunk_adjacency(views: &[Vec<usize>], keys: &[String], centres: &[Vec3]) -> Vec<Vec<usize>> {
    let n = views.len();
    let mut edges: Vec<Vec<usize>> = vec![Vec::new(); n];
    let link = |edges: &mut Vec<Vec<usize>>, a: usize, b: usize| {
        if a != b {
            edges[a].push(b);
            edges[b].push(a);
        }
    };
    let mut holders: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for (c, vs) in views.iter().enumerate() {
        for &v in vs {
            holders.entry(v).or_default().push(c);
        }
    }
    for hs in holders.values() {
        for (i, &a) in hs.iter().enumerate() {
            for &b in &hs[i + 1..] {
                link(&mut edges, a, b);
            }
        }
    }
    let mut by_parent: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (c, k) in keys.iter().enumerate() {
        // Tree keys only (bits); temporal windows have no siblings.
        if k.len() > 1 && k.bytes().all(|b| b == b'0' || b == b'1') {
            by_parent.entry(&k[..k.len() - 1]).or_default().push(c);
        }
    }
    for sib in by_parent.values() {
        for (i, &a) in sib.iter().enumerate() {
            for &b in &sib[i + 1..] {
                if keys[a].len() == keys[b].len() {
                    link(&mut edges, a, b);
                }
            }
        }
    }
    for c in 0..n {
        if edges[c].is_empty() && n > 1 {
            let nearest = (0..n)
                .filter(|&o| o != c)
                .min_by(|&a, &b| {
                    (centres[a] - centres[c])
                        .norm()
                        .total_cmp(&(centres[b] - centres[c]).norm())
                        .then(a.cmp(&b))
                })
                .expect("n > 1");
            link(&mut edges, c, nearest);
        }
    }
    for (c, e) in edges.iter_mut().enumerate() {
        e.sort_unstable();
        e.dedup();
        e.sort_by(|&a, &b| {
            (centres[a] - centres[c])
                .norm()
                .total_cmp(&(centres[b] - centres[c]).norm())
                .then(a.cmp(&b))
        });
    }
    edges
}

/// Breadth-first order from the chunk nearest `start_point`, neighbours in their sorted order;
/// when the queue empties, restart from the unvisited chunk nearest the mean centre of the
/// visited ones. Returns chunk indices in processing order.
pub fn centre_out_order(
    adjacency: &[Vec<usize>],
    centres: &[Vec3],
    start_point: &Vec3,
) -> Vec<usize> {
    let n = adjacency.len();
    let mut visited = vec![false; n];
    let mut order = Vec::with_capacity(n);
    let nearest_unvisited = |visited: &[bool], p: &Vec3| {
        (0..n).filter(|&c| !visited[c]).min_by(|&a, &b| {
            (centres[a] - p)
                .norm()
                .total_cmp(&(centres[b] - p).norm())
                .then(a.cmp(&b))
        })
    };
    let mut sum = Vec3::zeros();
    let mut next_start = nearest_unvisited(&visited, start_point);
    while let Some(start) = next_start {
        let mut queue = VecDeque::from([start]);
        visited[start] = true;
        while let Some(c) = queue.pop_front() {
            order.push(c);
            sum += centres[c];
            for &nb in &adjacency[c] {
                if !visited[nb] {
                    visited[nb] = true;
                    queue.push_back(nb);
                }
            }
        }
        let mean = sum / order.len() as f64;
        next_start = nearest_unvisited(&visited, &mean);
    }
    order
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_in_the_middle_and_spreads_out() {
        // Five chunks on a line sharing views with their neighbours.
        let views: Vec<Vec<usize>> = (0..5).map(|i| vec![2 * i, 2 * i + 1, 2 * i + 2]).collect();
        let keys: Vec<String> = ["000", "001", "01", "10", "11"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let centres: Vec<Vec3> = (0..5)
            .map(|i| Vec3::new(i as f64 * 10.0, 0.0, 0.0))
            .collect();
        let adj = chunk_adjacency(&views, &keys, &centres);
        assert_eq!(adj[2], vec![1, 3]);
        let order = centre_out_order(&adj, &centres, &Vec3::new(20.0, 0.0, 0.0));
        assert_eq!(order, vec![2, 1, 3, 0, 4]);
    }

    #[test]
    fn disconnected_groups_are_all_visited() {
        let views = vec![vec![0], vec![1], vec![2]];
        let keys: Vec<String> = ["00", "01", "1"].iter().map(|s| s.to_string()).collect();
        let centres = vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(100.0, 0.0, 0.0),
        ];
        let adj = chunk_adjacency(&views, &keys, &centres);
        // The isolated chunk 2 links to its nearest centre.
        assert_eq!(adj[2], vec![1]);
        let order = centre_out_order(&adj, &centres, &Vec3::new(0.0, 0.0, 0.0));
        assert_eq!(order, vec![0, 1, 2]);
    }
}
