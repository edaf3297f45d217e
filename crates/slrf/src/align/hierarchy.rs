//! The order in which chunks are merged after their leaf anchoring (SPEC-SLRF §6): post-order
//! over the footprint tree (the child subtree with more chunks anchors, the other is moved onto
//! it), or a chain in acquisition order for the temporal baseline.

use serde::{Deserialize, Serialize};

/// One merge: the chunks of `moved` are aligned onto the chunks of `anchor` (positions in the
/// plan's chunk list) and every moved chunk's transform is updated.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct MergeStep {
    /// Tree node (key prefix) or `chain:<k>` for the temporal chain.
    pub node: String,
    pub anchor: Vec<usize>,
    pub moved: Vec<usize>,
}

/// Post-order merges over the tree given by the leaf keys (0/1 paths from the root). Children
/// are merged at their true parent whatever their depth.
pub fn tree_merge_steps(keys: &[String]) -> Vec<MergeStep> {
    let all: Vec<usize> = (0..keys.len()).collect();
    let mut steps = Vec::new();
    subtree(keys, &all, String::new(), &mut steps);
    steps
}

/// Merges the subtree of `prefix` (chunks `members`) and returns its chunks.
fn subtree(keys: &[String], members: &[usize], prefix: String, steps: &mut Vec<MergeStep>) {
    if members.len() <= 1 {
        return;
    }
    let depth = prefix.len();
    let side = |bit: char| -> Vec<usize> {
        members
            .iter()
            .copied()
            .filter(|&i| keys[i][depth..].starts_with(bit))
            .collect()
    };
    let (zero, one) = (side('0'), side('1'));
    if zero.len() + one.len() < members.len() {
        // A key that ends here while others go deeper cannot come from a tree; merge what is
        // left in key order so no chunk is ever skipped.
        let mut anchor = vec![members[0]];
        for &m in &members[1..] {
            steps.push(MergeStep {
                node: prefix.clone(),
                anchor: anchor.clone(),
                moved: vec![m],
            });
            anchor.push(m);
        }
        return;
    }
    if zero.is_empty() || one.is_empty() {
        let only = if zero.is_empty() { one } else { zero };
        let bit = &keys[only[0]][depth..depth + 1];
        subtree(keys, &only, format!("{prefix}{bit}"), steps);
        return;
    }
    subtree(keys, &zero, format!("{prefix}0"), steps);
    subtree(keys, &one, format!("{prefix}1"), steps);
    let (anchor, moved) = if one.len() > zero.len() {
        (one, zero)
    } else {
        (zero, one)
    };
    steps.push(MergeStep {
        node: prefix,
        anchor,
        moved,
    });
}

/// The temporal chain: window k is aligned onto windows 0..k (already placed).
pub fn chain_merge_steps(n: usize) -> Vec<MergeStep> {
    (1..n)
        .map(|k| MergeStep {
            node: format!("chain:{k}"),
            anchor: (0..k).collect(),
            moved: vec![k],
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys(k: &[&str]) -> Vec<String> {
        k.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn post_order_merges_children_before_parents_at_their_true_parent() {
        // A shallow leaf "0" beside a deep subtree "1…".
        let k = keys(&["0", "100", "101", "11"]);
        let steps = tree_merge_steps(&k);
        let nodes: Vec<&str> = steps.iter().map(|s| s.node.as_str()).collect();
        assert_eq!(nodes, vec!["10", "1", ""]);
        assert_eq!(steps[0].anchor, vec![1]);
        assert_eq!(steps[0].moved, vec![2]);
        assert_eq!(steps[1].anchor, vec![1, 2]);
        assert_eq!(steps[1].moved, vec![3]);
        // The larger subtree anchors at the root.
        assert_eq!(steps[2].anchor, vec![1, 2, 3]);
        assert_eq!(steps[2].moved, vec![0]);
    }

    #[test]
    fn every_chunk_but_one_is_moved_exactly_once_at_its_level() {
        let k = keys(&["000", "001", "01", "10", "110", "111"]);
        let steps = tree_merge_steps(&k);
        assert_eq!(steps.len(), 5);
        let last = steps.last().unwrap();
        assert_eq!(last.anchor.len() + last.moved.len(), 6);
        assert_eq!(tree_merge_steps(&keys(&[""])), vec![]);
        assert_eq!(chain_merge_steps(3)[1].anchor, vec![0, 1]);
    }
}
