//! The COPC octree: which node each point goes to.
//!
//! The cube around the cloud is split into nodes; a node at level d has 2^d nodes per axis and
//! a grid of [`CELLS`]³ cells, so the root's point spacing is the cube's edge / [`CELLS`] and
//! every level halves it. A point lives in exactly one node, the coarsest one whose cell
//! under it is still free: each level keeps one point per cell and passes the others down,
//! so any level read with its ancestors is an even subsample of the cloud (what a viewer draws
//! while it streams the finer levels).
//!
//! Which point keeps a cell is decided by a fixed pseudo-random rank of the point's index,
//! not by the order the points arrive in (the fused cloud comes chunk by chunk, and taking
//! the first point would favour one corner of every cell).
//!
//! One sort does it: every point gets the Morton code of its cell on the finest grid there is
//! (2^21 cells per axis), so the cells and nodes of every level are runs of equal code
//! prefixes in that order. Each level is then one pass over the sorted points, and the nodes
//! come out grouped with their points in Morton order (neighbours together for the LAZ coder).
//! The result does not depend on the thread count.

use rayon::prelude::*;
use std::collections::{HashMap, HashSet};

/// Cells per node edge (the grid that decides which points a node keeps): 128, as the COPC
/// writers PDAL and Untwine use, so a node of a surface holds up to ~16k points.
pub const CELLS: u64 = 128;
pub(crate) const CELL_BITS: u32 = CELLS.trailing_zeros();

/// Bits per axis of the finest grid: three axes fill a u64 Morton code.
const AXIS_BITS: u32 = 21;

/// The deepest level: the last one whose cells the finest grid resolves (128 · 2^14 = 2^21).
pub const MAX_LEVEL: u32 = AXIS_BITS - CELL_BITS;

/// A leaf node with fewer points than this is folded into its parent: every node is one LAZ
/// chunk, and starting a chunk costs about as much as coding a few thousand points (the
/// coder's models are set up afresh), while viewers gain nothing from tiny nodes.
pub const MIN_LEAF_POINTS: usize = 4096;

/// Marks a point not yet placed in a level.
const UNPLACED: u8 = u8::MAX;

/// The octree's cube: centre and half the edge (the values of the COPC info VLR).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cube {
    pub center: [f64; 3],
    pub halfsize: f64,
}

impl Cube {
    /// The smallest cube centred on the points' bounding box that holds them all; a cloud
    /// of one point (or all equal) gets a 1 m cube.
    pub fn around(min: [f64; 3], max: [f64; 3]) -> Cube {
        let center = std::array::from_fn(|k| 0.5 * (min[k] + max[k]));
        let extent = (0..3).map(|k| max[k] - min[k]).fold(0.0, f64::max);
        Cube {
            center,
            halfsize: if extent > 0.0 { 0.5 * extent } else { 0.5 },
        }
    }

    /// Point spacing at the root (the COPC info's `spacing`).
    pub fn root_spacing(&self) -> f64 {
        2.0 * self.halfsize / CELLS as f64
    }

    /// The cell under `p` on the finest grid, one index per axis in [0, 2^21). The cell at
    /// level d is this index shifted right by (MAX_LEVEL − d).
    fn finest_cell(&self, p: &[f64; 3]) -> [u64; 3] {
        let per_axis = 1u64 << AXIS_BITS;
        let size = 2.0 * self.halfsize / per_axis as f64;
        std::array::from_fn(|k| {
            let lo = self.center[k] - self.halfsize;
            // Points on the far faces belong to the last cell; rounding may put one a hair
            // outside the cube, which clamps to the nearest cell.
            let i = ((p[k] - lo) / size).floor();
            (i.max(0.0) as u64).min(per_axis - 1)
        })
    }
}

/// An octree node: level and position among the 2^level nodes of each axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct NodeKey {
    pub level: u32,
    pub x: u32,
    pub y: u32,
    pub z: u32,
}

impl NodeKey {
    /// The order of nodes in the file: level by level, Morton order within a level (the
    /// order the sorted points give).
    pub fn file_order(&self) -> (u32, u64) {
        let [x, y, z] = [self.x, self.y, self.z].map(u64::from);
        (self.level, morton([x, y, z]))
    }
}

/// The points of one node, in the order they are stored (`P`: how a point is referred to).
#[derive(Clone, Debug, PartialEq)]
pub struct Node<P = u32> {
    pub key: NodeKey,
    pub points: Vec<P>,
}

/// The deepest level worth making for points stored at `resolution` (the LAS scale): the
/// first whose cells are smaller than two quanta, since finer cells cannot separate points.
pub fn deepest_level(cube: &Cube, resolution: f64) -> u32 {
    let mut level = 0;
    while level < MAX_LEVEL && 2.0 * cube.halfsize / ((CELLS << level) as f64) > 2.0 * resolution {
        level += 1;
    }
    level
}

/// A fixed pseudo-random rank for point `i` (the SplitMix64 finaliser, a bijection of u64,
/// so ranks never tie).
fn rank(i: u32) -> u64 {
    let mut z = u64::from(i).wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Spreads the low 21 bits of `v` to every third bit.
fn spread(v: u64) -> u64 {
    let mut x = v & 0x1f_ffff;
    x = (x | (x << 32)) & 0x001f_0000_0000_ffff;
    x = (x | (x << 16)) & 0x001f_0000_ff00_00ff;
    x = (x | (x << 8)) & 0x100f_00f0_0f00_f00f;
    x = (x | (x << 4)) & 0x10c3_0c30_c30c_30c3;
    x = (x | (x << 2)) & 0x1249_2492_4924_9249;
    x
}

/// The inverse of [`spread`].
fn gather(v: u64) -> u64 {
    let mut x = v & 0x1249_2492_4924_9249;
    x = (x | (x >> 2)) & 0x10c3_0c30_c30c_30c3;
    x = (x | (x >> 4)) & 0x100f_00f0_0f00_f00f;
    x = (x | (x >> 8)) & 0x001f_0000_ff00_00ff;
    x = (x | (x >> 16)) & 0x001f_0000_0000_ffff;
    x = (x | (x >> 32)) & 0x1f_ffff;
    x
}

fn morton(c: [u64; 3]) -> u64 {
    (spread(c[0]) << 2) | (spread(c[1]) << 1) | spread(c[2])
}

/// The Morton code of the finest cell under `p`: its cells and nodes at every level are
/// prefixes of it.
pub fn code_of(cube: &Cube, p: &[f64; 3]) -> u64 {
    morton(cube.finest_cell(p))
}

/// The node at `level` holding the finest cell `code`.
pub fn node_of(code: u64, level: u32) -> NodeKey {
    let node = code >> (3 * (AXIS_BITS - level));
    NodeKey {
        level,
        x: gather(node >> 2) as u32,
        y: gather(node >> 1) as u32,
        z: gather(node) as u32,
    }
}

/// A point to place: its finest cell's Morton code, its index in the whole cloud (which
/// decides its rank and breaks ties of equal codes) and where the caller keeps it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placed {
    pub code: u64,
    pub index: u32,
    pub local: u32,
}

/// A sorted point and the level it is placed in.
#[derive(Clone, Copy)]
struct Sorted {
    point: Placed,
    level: u8,
}

/// Places the points of `run` (one cell at some level, or a union of whole cells) at `level`:
/// per cell of that level (`shift`: the code bits below it), the unplaced point of lowest rank,
/// or every unplaced point at the deepest level.
fn place_level(run: &mut [Sorted], level: u32, shift: u32, last: bool) {
    let mut start = 0;
    while start < run.len() {
        let cell = run[start].point.code >> shift;
        let mut end = start;
        let mut best: Option<usize> = None;
        while end < run.len() && run[end].point.code >> shift == cell {
            if run[end].level == UNPLACED {
                if last {
                    run[end].level = level as u8;
                } else if best.is_none_or(|b| rank(run[end].point.index) < rank(run[b].point.index))
                {
                    best = Some(end);
                }
            }
            end += 1;
        }
        if let Some(b) = best {
            run[b].level = level as u8;
        }
        start = end;
    }
}

/// Splits `sorted` at root-cell boundaries into about `parts` runs (cells never straddle).
fn split_runs(sorted: &mut [Sorted], parts: usize) -> Vec<&mut [Sorted]> {
    let root_shift = 3 * (AXIS_BITS - CELL_BITS);
    let target = sorted.len().div_ceil(parts.max(1)).max(1);
    let mut out = Vec::new();
    let mut rest = sorted;
    while !rest.is_empty() {
        let mut cut = target.min(rest.len());
        while cut < rest.len()
            && rest[cut].point.code >> root_shift == rest[cut - 1].point.code >> root_shift
        {
            cut += 1;
        }
        let (head, tail) = rest.split_at_mut(cut);
        out.push(head);
        rest = tail;
    }
    out
}

/// Distributes the points over the octree, down to `deepest` (which takes every point left).
/// Nodes come level by level, in Morton order within a level, their points in Morton order.
/// Empty nodes are left out; every node's parent holds points (a point only descends from a
/// cell that is taken).
/// `point(i)` gives point i of `count` (so the caller need not hold them as f64). Small leaves
/// are then folded into their parents ([`MIN_LEAF_POINTS`]). (The writer places points
/// through [`subtrees`]; this is the whole tree at once, for the tests.)
#[cfg(test)]
pub fn build(
    count: usize,
    point: impl Fn(usize) -> [f64; 3] + Sync,
    cube: &Cube,
    deepest: u32,
) -> Vec<Node> {
    let points: Vec<Placed> = (0..count)
        .into_par_iter()
        .map(|i| Placed {
            code: code_of(cube, &point(i)),
            index: i as u32,
            local: i as u32,
        })
        .collect();
    subtrees(points, deepest, 0).nodes
}

/// The nodes of the subtrees below `split` (levels `split` and deeper) holding some points,
/// and those points' parts of the nodes above (levels under `split`), which hold other
/// subtrees' points too.
pub struct Subtrees {
    /// Levels `split` and deeper, small leaves folded, points by `local`, in file order.
    pub nodes: Vec<Node>,
    /// Subtree roots (level `split` > 0) that are small leaves: the finish folds them into
    /// their parents ([`fold_top`]).
    pub spilled: Vec<Node>,
    /// Levels under `split`: these points of each node, in the node's order.
    pub top: Vec<Node<Placed>>,
}

/// Places `points`, which must be every point of the cloud within some nodes of level
/// `split` (at most [`CELL_BITS`]: each root cell then lies in one node of that level, and a
/// point's level depends only on the points of its root cell), and folds what can be folded
/// without the other subtrees. With `split` 0 and every point, the whole tree.
pub fn subtrees(points: Vec<Placed>, deepest: u32, split: u32) -> Subtrees {
    let split = split.min(CELL_BITS);
    let (nodes, top) = levels(points, deepest, split);
    let (nodes, spilled) = fold_small_leaves(nodes, split, &HashSet::new());
    Subtrees {
        nodes,
        spilled,
        top,
    }
}

/// The nodes of every level, one point per cell, before any folding: those of levels under
/// `split` apart, with their points' codes and indices.
fn levels(points: Vec<Placed>, deepest: u32, split: u32) -> (Vec<Node>, Vec<Node<Placed>>) {
    let deepest = deepest.min(MAX_LEVEL);
    let mut sorted: Vec<Sorted> = points
        .into_par_iter()
        .map(|point| Sorted {
            point,
            level: UNPLACED,
        })
        .collect();
    // Equal codes keep index order, so the order is the same on any number of threads.
    sorted.par_sort_unstable_by_key(|s| (s.point.code, s.point.index));
    let parts = 8 * rayon::current_num_threads();
    for level in 0..=deepest {
        let shift = 3 * (MAX_LEVEL - level);
        let last = level == deepest;
        split_runs(&mut sorted, parts)
            .into_par_iter()
            .for_each(|run| place_level(run, level, shift, last));
    }
    // One pass: each level's nodes come in Morton order, as the sorted points do.
    let mut per_level: Vec<Vec<Node>> = vec![Vec::new(); deepest as usize + 1];
    let mut top: Vec<Vec<Node<Placed>>> = vec![Vec::new(); split.min(deepest + 1) as usize];
    for s in &sorted {
        let level = u32::from(s.level);
        let key = node_of(s.point.code, level);
        if level < split {
            push_point(&mut top[level as usize], key, s.point);
        } else {
            push_point(&mut per_level[level as usize], key, s.point.local);
        }
    }
    (
        per_level.into_iter().flatten().collect(),
        top.into_iter().flatten().collect(),
    )
}

/// Appends a point to the last node of `nodes`, or to a new node after it.
fn push_point<P>(nodes: &mut Vec<Node<P>>, key: NodeKey, point: P) {
    match nodes.last_mut() {
        Some(node) if node.key == key => node.points.push(point),
        _ => nodes.push(Node {
            key,
            points: vec![point],
        }),
    }
}

pub fn parent(key: NodeKey) -> NodeKey {
    NodeKey {
        level: key.level - 1,
        x: key.x / 2,
        y: key.y / 2,
        z: key.z / 2,
    }
}

/// Folds leaves of under [`MIN_LEAF_POINTS`] into their parents, deepest level first (a
/// parent left a small leaf folds in turn), down to the nodes of level `floor` + 1. A parent
/// keeps its own points first, then those of its folded children in node order. Nodes of level
/// `floor` > 0 that are small leaves would fold into a parent not among `nodes`: they are
/// returned apart. `with_children`: nodes that have children kept elsewhere.
fn fold_small_leaves<P>(
    mut nodes: Vec<Node<P>>,
    floor: u32,
    with_children: &HashSet<NodeKey>,
) -> (Vec<Node<P>>, Vec<Node<P>>) {
    let index: HashMap<NodeKey, usize> =
        nodes.iter().enumerate().map(|(i, n)| (n.key, i)).collect();
    let mut has_children: Vec<bool> = nodes
        .iter()
        .map(|n| with_children.contains(&n.key))
        .collect();
    let mut folded = vec![false; nodes.len()];
    let mut spilled = Vec::new();
    let deepest = nodes.last().map_or(0, |n| n.key.level);
    for level in (floor.max(1)..=deepest).rev() {
        // Nodes are ordered by level, so this level's are one range, in node order.
        let start = nodes.partition_point(|n| n.key.level < level);
        let end = nodes.partition_point(|n| n.key.level <= level);
        for i in start..end {
            let small = !has_children[i] && nodes[i].points.len() < MIN_LEAF_POINTS;
            if level == floor {
                if small {
                    spilled.push(i);
                }
                continue;
            }
            let p = index[&parent(nodes[i].key)];
            if small {
                let points = std::mem::take(&mut nodes[i].points);
                nodes[p].points.extend(points);
                folded[i] = true;
            } else {
                has_children[p] = true;
            }
        }
    }
    let mut kept = Vec::with_capacity(nodes.len());
    let mut apart = Vec::with_capacity(spilled.len());
    let mut spilled = spilled.into_iter().peekable();
    for (i, (n, f)) in nodes.into_iter().zip(folded).enumerate() {
        if spilled.next_if_eq(&i).is_some() {
            apart.push(n);
        } else if !f {
            kept.push(n);
        }
    }
    (kept, apart)
}

/// The nodes above the subtrees (levels under the split), put together from the subtrees'
/// parts of them (`top`: one node per key, in any order, its points in the order of the whole
/// tree),
/// with the subtree roots that are small leaves (`spilled`) folded into them and small leaves
/// folded as in [`build`]; `kept_roots`: the subtree roots kept as nodes.
pub fn fold_top<P>(
    top: Vec<Node<P>>,
    mut spilled: Vec<Node<P>>,
    kept_roots: &[NodeKey],
) -> Vec<Node<P>> {
    let mut top = top;
    top.sort_by_key(|n| n.key.file_order());
    spilled.sort_by_key(|n| n.key.file_order());
    let index: HashMap<NodeKey, usize> = top.iter().enumerate().map(|(i, n)| (n.key, i)).collect();
    for root in spilled {
        // A node's parent always holds points, so it is among the nodes above.
        if let Some(&p) = index.get(&parent(root.key)) {
            top[p].points.extend(root.points);
        }
    }
    let with_children: HashSet<NodeKey> = kept_roots
        .iter()
        .filter(|k| k.level > 0)
        .map(|&k| parent(k))
        .collect();
    fold_small_leaves(top, 0, &with_children).0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_points(n: usize, step: f64) -> Vec<[f64; 3]> {
        (0..n * n)
            .map(|i| {
                let (x, y) = ((i % n) as f64 * step, (i / n) as f64 * step);
                [x, y, (x * 0.3).sin() * 2.0]
            })
            .collect()
    }

    fn bounds(points: &[[f64; 3]]) -> ([f64; 3], [f64; 3]) {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in points {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        (lo, hi)
    }

    /// Every level of the whole cloud, before folding.
    fn whole_levels(points: &[[f64; 3]], cube: &Cube, deepest: u32) -> Vec<Node> {
        let placed = (0..points.len())
            .map(|i| Placed {
                code: code_of(cube, &points[i]),
                index: i as u32,
                local: i as u32,
            })
            .collect();
        levels(placed, deepest, 0).0
    }

    /// The cell of `p` at `level` (CELLS · 2^level per axis).
    fn cell(cube: &Cube, p: &[f64; 3], level: u32) -> [u64; 3] {
        cube.finest_cell(p).map(|c| c >> (MAX_LEVEL - level))
    }

    #[test]
    fn morton_codes_round_trip() {
        for c in [
            [0, 0, 0],
            [1, 2, 3],
            [0x1f_ffff, 0, 0x15_5555],
            [7, 0x10_0000, 9],
        ] {
            let code = morton(c);
            assert_eq!([gather(code >> 2), gather(code >> 1), gather(code)], c);
        }
    }

    #[test]
    fn every_point_once_in_a_node_that_contains_it() {
        let points = grid_points(300, 0.37);
        let (lo, hi) = bounds(&points);
        let cube = Cube::around(lo, hi);
        let deepest = deepest_level(&cube, 0.001);
        let nodes = build(points.len(), |i| points[i], &cube, deepest);
        let mut seen = vec![0u8; points.len()];
        for node in &nodes {
            let size = 2.0 * cube.halfsize / f64::from(1u32 << node.key.level);
            let origin = [node.key.x, node.key.y, node.key.z];
            for &i in &node.points {
                seen[i as usize] += 1;
                let p = points[i as usize];
                for k in 0..3 {
                    let lo = cube.center[k] - cube.halfsize + f64::from(origin[k]) * size;
                    assert!(
                        p[k] >= lo - 1e-9 && p[k] <= lo + size + 1e-9,
                        "{p:?} {node:?}"
                    );
                }
            }
        }
        assert!(seen.iter().all(|&s| s == 1));
        // Level by level, no node twice, and every node's parent is there.
        assert!(nodes.windows(2).all(|w| w[0].key.level <= w[1].key.level));
        let keys: std::collections::HashSet<_> = nodes.iter().map(|n| n.key).collect();
        assert_eq!(keys.len(), nodes.len());
        for n in &nodes {
            if n.key.level > 0 {
                let parent = NodeKey {
                    level: n.key.level - 1,
                    x: n.key.x / 2,
                    y: n.key.y / 2,
                    z: n.key.z / 2,
                };
                assert!(keys.contains(&parent), "{:?} has no parent", n.key);
            }
        }
    }

    #[test]
    fn each_level_keeps_one_point_per_cell_and_passes_the_rest_down() {
        let points = grid_points(400, 0.25);
        let (lo, hi) = bounds(&points);
        let cube = Cube::around(lo, hi);
        let nodes = whole_levels(&points, &cube, deepest_level(&cube, 0.001));
        let deepest = nodes.last().unwrap().key.level;
        for level in 0..deepest {
            let here: Vec<u32> = nodes
                .iter()
                .filter(|n| n.key.level == level)
                .flat_map(|n| n.points.iter().copied())
                .collect();
            let cells: std::collections::HashSet<_> = here
                .iter()
                .map(|&i| cell(&cube, &points[i as usize], level))
                .collect();
            assert_eq!(cells.len(), here.len(), "level {level}: one point per cell");
            // Every point deeper down lies in a cell taken at this level.
            for n in nodes.iter().filter(|n| n.key.level > level) {
                for &i in &n.points {
                    assert!(cells.contains(&cell(&cube, &points[i as usize], level)));
                }
            }
        }
        // 100 m square in a 128-cell grid of 0.78 m: about 128² root points over the whole
        // square.
        let root = &nodes[0].points;
        assert!(
            root.len() > 10_000 && root.len() <= 128 * 128 * 2,
            "{}",
            root.len()
        );
        let (rlo, rhi) = bounds(&root.iter().map(|&i| points[i as usize]).collect::<Vec<_>>());
        assert!(rlo[0] - lo[0] < 1.0 && hi[0] - rhi[0] < 1.0);
        assert!(rlo[1] - lo[1] < 1.0 && hi[1] - rhi[1] < 1.0);
    }

    #[test]
    fn the_same_tree_whatever_the_thread_count() {
        let points = grid_points(200, 0.11);
        let (lo, hi) = bounds(&points);
        let cube = Cube::around(lo, hi);
        let build_with = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| {
                    build(
                        points.len(),
                        |i| points[i],
                        &cube,
                        deepest_level(&cube, 0.001),
                    )
                })
        };
        assert_eq!(build_with(1), build_with(3));
    }

    #[test]
    fn coincident_points_end_in_the_deepest_level() {
        let points = vec![[5.0, 5.0, 5.0]; 10];
        let cube = Cube::around([5.0; 3], [5.0; 3]);
        assert_eq!(cube.halfsize, 0.5);
        let deepest = deepest_level(&cube, 0.001);
        let nodes = whole_levels(&points, &cube, deepest);
        let total: usize = nodes.iter().map(|n| n.points.len()).sum();
        assert_eq!(total, 10);
        assert_eq!(nodes.last().unwrap().key.level, deepest);
        assert_eq!(nodes.last().unwrap().points.len(), 10 - deepest as usize);
        // All of them small: folded into the root.
        let folded = build(points.len(), |i| points[i], &cube, deepest);
        assert_eq!(folded.len(), 1);
        assert_eq!(folded[0].points.len(), 10);
    }

    #[test]
    fn small_leaves_fold_into_their_parents() {
        let points = grid_points(500, 0.2);
        let (lo, hi) = bounds(&points);
        let cube = Cube::around(lo, hi);
        let deepest = deepest_level(&cube, 0.001);
        let before = whole_levels(&points, &cube, deepest);
        let after = build(points.len(), |i| points[i], &cube, deepest);
        assert!(after.len() < before.len());
        let keys: std::collections::HashSet<_> = after.iter().map(|n| n.key).collect();
        for n in &after {
            let has_child = after
                .iter()
                .any(|c| c.key.level == n.key.level + 1 && parent(c.key) == n.key);
            assert!(
                n.key.level == 0 || has_child || n.points.len() >= MIN_LEAF_POINTS,
                "{:?}: a small leaf left",
                n.key
            );
            if n.key.level > 0 {
                assert!(keys.contains(&parent(n.key)));
            }
        }
        // A node keeps its own points first; every point is still in exactly one node.
        let mut all: Vec<u32> = after.iter().flat_map(|n| n.points.clone()).collect();
        all.sort_unstable();
        assert!(all.iter().copied().eq(0..points.len() as u32));
        for n in &after {
            if let Some(b) = before.iter().find(|b| b.key == n.key) {
                assert_eq!(n.points[..b.points.len()], b.points[..]);
            }
        }
    }
}
