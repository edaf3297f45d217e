//! The adaptive binary tree over footprint centres (SPEC-SLRF §2). Every view is core in
//! exactly one leaf; no view is ever dropped.

/// Limits of the tree.
#[derive(Clone, Copy, Debug)]
pub struct TreeLimits {
    /// A node with at most this many views is a leaf.
    pub target_core: usize,
    /// Children below this size are avoided (see [`build_tree`]).
    pub min_chunk_size: usize,
    /// Largest chunk the predictor takes.
    pub max_views: usize,
}

/// A leaf: its key (path of 0/1 bits from the root), region in the flight frame
/// `[xmin, ymin, xmax, ymax]`, and members (indices into the centre list), ascending.
#[derive(Clone, Debug, PartialEq)]
pub struct Leaf {
    pub key: String,
    pub region: [f64; 4],
    pub members: Vec<usize>,
}

fn extent(centres: &[[f64; 2]], members: &[usize], axis: usize) -> f64 {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &m in members {
        let v = centres[m][axis];
        if v.is_finite() {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if hi >= lo {
        hi - lo
    } else {
        0.0
    }
}

/// Split `members` in two at the median of `axis`. Ties are broken by index, so the result is
/// deterministic. Returns (left, right, threshold between the two median neighbours).
fn median_split(centres: &[[f64; 2]], members: &mut [usize], axis: usize, mid: usize) -> f64 {
    let key = |i: usize| {
        let v = centres[i][axis];
        if v.is_finite() {
            v
        } else {
            f64::NEG_INFINITY // non-finite entries go to the left (smaller) side
        }
    };
    members.select_nth_unstable_by(mid, |&a, &b| key(a).total_cmp(&key(b)).then(a.cmp(&b)));
    let max_left = members[..mid]
        .iter()
        .map(|&i| key(i))
        .fold(f64::NEG_INFINITY, f64::max);
    let min_right = key(members[mid]);
    0.5 * (max_left + min_right)
}

/// Build the tree. The root splits along-track (axis 0); other nodes split the axis with the
/// largest spread of their footprint centres, at the median. A split that would leave a child
/// with fewer than `min_chunk_size` views is moved so both keep that many; when the node is
/// too small for that it stays a leaf if it fits in one chunk (≤ `max_views`), and is split
/// at the median otherwise. Leaves come out left-first (depth-first).
pub fn build_tree(centres: &[[f64; 2]], root_region: [f64; 4], limits: TreeLimits) -> Vec<Leaf> {
    let mut leaves = Vec::new();
    let all: Vec<usize> = (0..centres.len()).collect();
    let mut stack = vec![(String::new(), root_region, all)];
    while let Some((key, region, mut members)) = stack.pop() {
        let n = members.len();
        let leaf_key = if key.is_empty() {
            "0".to_string()
        } else {
            key.clone()
        };
        if n <= limits.target_core.max(1) || n < 2 {
            members.sort_unstable();
            leaves.push(Leaf {
                key: leaf_key,
                region,
                members,
            });
            continue;
        }
        let axis = if key.is_empty() && extent(centres, &members, 0) > 1e-9 {
            0
        } else if extent(centres, &members, 1) > extent(centres, &members, 0) {
            1
        } else {
            0
        };
        let mut mid = n / 2;
        let min = limits.min_chunk_size;
        if mid < min || n - mid < min {
            if n >= 2 * min {
                mid = mid.clamp(min, n - min);
            } else if n <= limits.max_views {
                members.sort_unstable();
                leaves.push(Leaf {
                    key: leaf_key,
                    region,
                    members,
                });
                continue;
            }
        }
        let mut threshold = median_split(centres, &mut members, axis, mid);
        let (rmin, rmax) = (region[axis], region[axis + 2]);
        if !(threshold > rmin && threshold < rmax) {
            threshold = 0.5 * (rmin + rmax);
        }
        let right_members = members.split_off(mid);
        let mut left_region = region;
        left_region[axis + 2] = threshold;
        let mut right_region = region;
        right_region[axis] = threshold;
        // Right pushed first so the left child is processed first.
        stack.push((format!("{key}1"), right_region, right_members));
        stack.push((format!("{key}0"), left_region, members));
    }
    leaves
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(nx: usize, ny: usize) -> Vec<[f64; 2]> {
        (0..ny)
            .flat_map(|j| (0..nx).map(move |i| [i as f64 * 10.0, j as f64 * 8.0]))
            .collect()
    }

    #[test]
    fn every_view_is_core_once_and_leaves_are_bounded() {
        let c = grid(40, 25);
        let leaves = build_tree(
            &c,
            [-5.0, -4.0, 395.0, 196.0],
            TreeLimits {
                target_core: 21,
                min_chunk_size: 8,
                max_views: 30,
            },
        );
        let mut seen = vec![0; c.len()];
        for l in &leaves {
            assert!(
                l.members.len() <= 21 && l.members.len() >= 8,
                "{}",
                l.members.len()
            );
            for &m in &l.members {
                seen[m] += 1;
                let p = c[m];
                assert!(
                    p[0] >= l.region[0]
                        && p[0] <= l.region[2]
                        && p[1] >= l.region[1]
                        && p[1] <= l.region[3]
                );
            }
        }
        assert!(seen.iter().all(|&s| s == 1));
        // Keys are unique and prefix-free.
        for a in &leaves {
            for b in &leaves {
                if a.key != b.key {
                    assert!(!b.key.starts_with(&a.key));
                }
            }
        }
    }

    #[test]
    fn small_max_views_never_drops_a_view() {
        // M = 20 ⇒ target 14: a node of 15 cannot split into two children of ≥ 8, so it
        // stays one leaf (the reference drops the smaller half).
        let c = grid(15, 1);
        let leaves = build_tree(
            &c,
            [-1.0, -1.0, 141.0, 1.0],
            TreeLimits {
                target_core: 14,
                min_chunk_size: 8,
                max_views: 20,
            },
        );
        assert_eq!(leaves.len(), 1);
        assert_eq!(leaves[0].members.len(), 15);
        assert_eq!(leaves[0].key, "0");
    }

    #[test]
    fn identical_centres_still_split() {
        let c = vec![[1.0, 1.0]; 50];
        let leaves = build_tree(
            &c,
            [0.0, 0.0, 2.0, 2.0],
            TreeLimits {
                target_core: 21,
                min_chunk_size: 8,
                max_views: 30,
            },
        );
        assert_eq!(leaves.iter().map(|l| l.members.len()).sum::<usize>(), 50);
        assert!(leaves.iter().all(|l| l.members.len() <= 21));
    }
}
