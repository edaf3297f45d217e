//! Level-synchronous depth propagation: the chunks grouped by their breadth-first level from
//! the centre chunk. A chunk takes depth priors only from chunks of earlier levels, so all the
//! chunks of one level can run at once (`--workers N`) and give the same outputs for every N.
//! The sequential rule (each chunk takes priors from every chunk before it in processing
//! order) stays selectable.

use crate::plan::PlanChunk;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Which earlier chunks a chunk takes depth priors from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PropagationOrder {
    /// Every chunk before it in processing order (one chunk at a time).
    #[default]
    Sequential,
    /// The chunks of earlier breadth-first levels (a level's chunks may run in parallel).
    Level,
}

/// Each chunk's level, in processing order: the breadth-first distance from the first chunk
/// over the chunk adjacency. A chunk the first one does not reach starts a new search one
/// level past the deepest so far; levels never decrease along the processing order (a chunk
/// whose distance is smaller than its predecessor's takes the predecessor's level), so a level
/// is one run of consecutive chunks.
pub fn propagation_levels(chunks: &[PlanChunk]) -> Vec<usize> {
    let n = chunks.len();
    let mut distance: Vec<Option<usize>> = vec![None; n];
    let mut next_start = 0;
    for start in 0..n {
        if distance[start].is_some() {
            continue;
        }
        distance[start] = Some(next_start);
        let mut queue = VecDeque::from([start]);
        while let Some(c) = queue.pop_front() {
            let d = distance[c].unwrap_or(0);
            next_start = next_start.max(d + 1);
            for &nb in &chunks[c].neighbors {
                if nb < n && distance[nb].is_none() {
                    distance[nb] = Some(d + 1);
                    queue.push_back(nb);
                }
            }
        }
    }
    let mut levels = Vec::with_capacity(n);
    for d in distance {
        let d = d.unwrap_or(0);
        let floor = levels.last().copied().unwrap_or(0);
        levels.push(d.max(floor));
    }
    levels
}

/// The consecutive runs of equal level: `(first, end)` chunk ranges.
pub fn level_ranges(levels: &[usize]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut start = 0;
    for k in 1..=levels.len() {
        if k == levels.len() || levels[k] != levels[start] {
            out.push((start, k));
            start = k;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunks(neighbors: &[&[usize]]) -> Vec<PlanChunk> {
        neighbors
            .iter()
            .enumerate()
            .map(|(id, nb)| PlanChunk {
                id,
                key: format!("{id}"),
                order: id,
                core: vec![],
                seam: vec![],
                neighbors: nb.to_vec(),
                core_views: vec![],
                seam_views: vec![],
                region: None,
                centre: [0.0; 3],
            })
            .collect()
    }

    #[test]
    fn breadth_first_levels_from_the_first_chunk() {
        // 0 is the centre; 1, 2 touch it; 3 touches 1; 4 is alone.
        let levels = propagation_levels(&chunks(&[&[1, 2], &[0, 3], &[0], &[1], &[]]));
        assert_eq!(levels, vec![0, 1, 1, 2, 3]);
        assert_eq!(level_ranges(&levels), vec![(0, 1), (1, 3), (3, 4), (4, 5)]);
    }

    #[test]
    fn levels_never_decrease_along_the_order() {
        // 2 is adjacent to 0 but comes after 1, which 0 does not reach (level 2): 2 keeps
        // level 2 rather than going back to 1.
        assert_eq!(
            propagation_levels(&chunks(&[&[2], &[], &[0]])),
            vec![0, 2, 2]
        );
    }
}
