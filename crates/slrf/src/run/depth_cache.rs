//! The depth cache of SPEC-SLRF §4: the confident depth of every view predicted so far, handed
//! to later chunks that contain the view as a depth prior. Core predictions replace an entry,
//! seam predictions only fill an empty one; an entry is dropped after the last chunk using it.
//! Depth is stored in metres after the chunk's leaf anchoring scale.

use geoff3d_core::predictor::Map2;
use std::collections::HashMap;

pub struct DepthCache {
    entries: HashMap<usize, Map2>,
    /// Chunks still to run that contain each view.
    remaining: HashMap<usize, usize>,
    peak_entries: usize,
}

impl DepthCache {
    /// `chunk_views[k]` = scene indices of the k-th chunk in processing order.
    pub fn new(chunk_views: &[Vec<usize>]) -> DepthCache {
        let mut remaining = HashMap::new();
        for views in chunk_views {
            for &v in views {
                *remaining.entry(v).or_insert(0) += 1;
            }
        }
        DepthCache {
            entries: HashMap::new(),
            remaining,
            peak_entries: 0,
        }
    }

    pub fn get(&self, view: usize) -> Option<&Map2> {
        self.entries.get(&view)
    }

    /// Record that a chunk with these views has run: its uses are counted down and entries no
    /// later chunk needs are evicted.
    pub fn chunk_done(&mut self, views: &[usize]) {
        for v in views {
            if let Some(r) = self.remaining.get_mut(v) {
                *r = r.saturating_sub(1);
                if *r == 0 {
                    self.remaining.remove(v);
                    self.entries.remove(v);
                }
            }
        }
    }

    /// Offer a prediction (after `chunk_done` for its chunk). Ignored when no later chunk uses
    /// the view, or when it is a seam prediction and an entry exists.
    pub fn offer(&mut self, view: usize, depth: Map2, is_core: bool) {
        if !self.remaining.contains_key(&view) {
            return;
        }
        if is_core || !self.entries.contains_key(&view) {
            self.entries.insert(view, depth);
            self.peak_entries = self.peak_entries.max(self.entries.len());
        }
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    pub fn peak_entries(&self) -> usize {
        self.peak_entries
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(x: f32) -> Map2 {
        Map2 {
            width: 1,
            height: 1,
            data: vec![x],
        }
    }

    #[test]
    fn core_replaces_seam_fills_and_entries_are_evicted() {
        let mut c = DepthCache::new(&[vec![1, 2], vec![2, 3], vec![2]]);
        c.chunk_done(&[1, 2]);
        c.offer(1, m(1.0), true); // view 1 is never used again
        c.offer(2, m(2.0), false);
        assert!(c.get(1).is_none());
        assert_eq!(c.get(2).unwrap().data[0], 2.0);
        c.chunk_done(&[2, 3]);
        c.offer(2, m(5.0), false); // seam: does not replace
        assert_eq!(c.get(2).unwrap().data[0], 2.0);
        c.offer(2, m(7.0), true); // core: replaces
        assert_eq!(c.get(2).unwrap().data[0], 7.0);
        c.chunk_done(&[2]);
        assert!(c.is_empty());
        assert_eq!(c.peak_entries(), 1);
    }
}
