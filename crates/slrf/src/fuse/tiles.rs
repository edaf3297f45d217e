//! Fusion in ground tiles: the voxel grid cut into columns of 2^TILE_SHIFT × 2^TILE_SHIFT
//! voxels on the ground axes (x, y), each column fused on its own. A voxel lies in one tile,
//! so every voxel sees the same points in the same order as in one grid and keeps the same
//! values; what changes is only the output order, which becomes tile by tile (rows of tiles
//! south to north, west to east within a row), first-touched order within a tile. That order
//! does not depend on how many threads add the points, and a run can fuse bands of tile rows
//! as separate tasks (`geoff3d run fuse`) whose outputs, concatenated band after band, are the
//! cloud of the whole run.

use super::column_index::{LocalVoxel, TileGrid};
use super::{
    empty_fused_cloud, voxel_index, zeroed_fused_cloud, CloudParts, VoxelKeep, VOXEL_RANGE,
};
use geoff3d_core::hash::IntegerHasher;
use geoff3d_io::ply::PointCloud;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::hash::BuildHasherDefault;

/// Voxels per tile edge, as a power of two: 128 voxels, 6.4 m at 5 cm, 64 m at 0.5 m (fine
/// enough to cut a survey into fusion bands at any voxel).
pub const TILE_SHIFT: u32 = 7;

/// Tile rows on each side of the origin (the grid's range in tiles).
pub const TILE_ROWS: i64 = VOXEL_RANGE >> TILE_SHIFT;

/// Independent parts of the grid that threads add to; a tile belongs to one. Fixed, so the
/// work split does not depend on the machine (and the output does not depend on it at all).
const SHARDS: usize = 64;

/// A point offered to the grid: position (scene frame), colour, confidence.
pub type FusedPoint = ([f64; 3], [u8; 3], f32);

/// A tile: voxel (x, y) indices shifted right by TILE_SHIFT (floor division). Ordered by row
/// (`ty`) first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct Tile {
    pub ty: i64,
    pub tx: i64,
}

/// The tile of a point, `None` outside the grid's range.
pub fn tile_of(p: &[f64; 3], voxel: f64) -> Option<Tile> {
    Some(tile_and_voxel(&voxel_index(p, voxel)?).0)
}

/// A voxel's tile and its place in the tile.
fn tile_and_voxel(i: &[i64; 3]) -> (Tile, LocalVoxel) {
    let edge = (1i64 << TILE_SHIFT) - 1;
    let tile = Tile {
        ty: i[1] >> TILE_SHIFT,
        tx: i[0] >> TILE_SHIFT,
    };
    let col = ((i[1] & edge) << TILE_SHIFT) | (i[0] & edge);
    // |i[2]| < VOXEL_RANGE = 2^20: it fits an i32.
    (
        tile,
        LocalVoxel {
            col: col as u32,
            z: i[2] as i32,
        },
    )
}

/// The tile row of a ground coordinate y (clamped to the grid's range), for bounds.
pub fn tile_row(y: f64, voxel: f64) -> i64 {
    let i = (y / voxel).floor();
    let i = if i.is_nan() {
        0
    } else {
        i.clamp(-(VOXEL_RANGE as f64), (VOXEL_RANGE - 1) as f64) as i64
    };
    i >> TILE_SHIFT
}

fn shard_of(t: Tile) -> usize {
    let mut h = (t.ty as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (t.tx as u64);
    h = (h ^ (h >> 31)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    (h >> 40) as usize % SHARDS
}

type TileMap = HashMap<Tile, TileGrid, BuildHasherDefault<IntegerHasher>>;

/// The tiled grid. With `rows`, only points in tile rows `rows.0 .. rows.1` are fused (one
/// band of a run fused as separate tasks); the others are not counted.
pub struct TiledGrid {
    voxel: f64,
    keep: VoxelKeep,
    rows: Option<(i64, i64)>,
    shards: Vec<TileMap>,
    outside: u64,
}

impl TiledGrid {
    pub fn new(voxel: f64, keep: VoxelKeep) -> Self {
        TiledGrid {
            voxel,
            keep,
            rows: None,
            shards: (0..SHARDS).map(|_| TileMap::default()).collect(),
            outside: 0,
        }
    }

    /// A grid for the tile rows `first..end` only.
    pub fn band(voxel: f64, keep: VoxelKeep, first: i64, end: i64) -> Self {
        TiledGrid {
            rows: Some((first, end)),
            ..Self::new(voxel, keep)
        }
    }

    pub fn voxel(&self) -> f64 {
        self.voxel
    }

    fn wanted(&self, t: Tile) -> bool {
        self.rows.is_none_or(|(a, b)| (a..b).contains(&t.ty))
    }

    /// Add the points of one chunk, view after view: each tile receives its points in this
    /// order, whichever thread adds them.
    pub fn add_views(&mut self, views: &[Vec<FusedPoint>]) {
        let voxel = self.voxel;
        // Per view and shard, the indices of the points that go there (4 bytes a point rather
        // than a copy of it).
        let routed: Vec<(Vec<Vec<u32>>, u64)> = views
            .par_iter()
            .map(|pts| {
                let mut by_shard = vec![Vec::new(); SHARDS];
                let mut outside = 0u64;
                for (i, p) in pts.iter().enumerate() {
                    match tile_of(&p.0, voxel) {
                        Some(t) if self.wanted(t) => by_shard[shard_of(t)].push(i as u32),
                        Some(_) => {}
                        None => outside += 1,
                    }
                }
                (by_shard, outside)
            })
            .collect();
        // Out-of-range points belong to no band: counted by the whole-run grid only.
        if self.rows.is_none() {
            self.outside += routed.iter().map(|r| r.1).sum::<u64>();
        }
        let keep = self.keep;
        self.shards
            .par_iter_mut()
            .enumerate()
            .for_each(|(s, tiles)| {
                // Consecutive points mostly share a tile: look it up only when it changes.
                let mut current: Option<(Tile, &mut TileGrid)> = None;
                for (pts, (by_shard, _)) in views.iter().zip(&routed) {
                    for &i in &by_shard[s] {
                        let (p, rgb, conf) = &pts[i as usize];
                        let index = voxel_index(p, voxel).expect("routed points are in range");
                        let (t, local) = tile_and_voxel(&index);
                        if current.as_ref().map(|c| c.0) != Some(t) {
                            let grid = tiles
                                .entry(t)
                                .or_insert_with(|| TileGrid::new(keep, 2 * TILE_SHIFT));
                            current = Some((t, grid));
                        }
                        if let Some((_, grid)) = current.as_mut() {
                            grid.add(local, p, *rgb, *conf);
                        }
                    }
                }
            });
    }

    /// Points offered within the grid's range (and, for a band, within its rows).
    pub fn n_input(&self) -> u64 {
        self.shards
            .iter()
            .flat_map(|s| s.values())
            .map(|g| g.n_input())
            .sum()
    }

    /// Points offered outside the grid's range (not fused; whole-run grid only).
    pub fn n_outside(&self) -> u64 {
        self.outside
    }

    /// The fused cloud of every tile, tiles in order.
    pub fn into_cloud(self) -> PointCloud {
        self.into_cloud_and_rows().0
    }

    /// The fused cloud of every tile, tiles in order, and the points of each tile row that
    /// holds any, in order (where the point files' coding restarts: the same runs whether the
    /// rows are fused together or in bands).
    pub fn into_cloud_and_rows(self) -> (PointCloud, Vec<usize>) {
        let mut tiles: Vec<(Tile, TileGrid)> = self.shards.into_iter().flatten().collect();
        tiles.sort_unstable_by_key(|(t, _)| *t);
        // Every index goes before the output is allocated: only the cells and the output are
        // in memory at once, as with one grid.
        for (_, grid) in &mut tiles {
            grid.seal();
        }
        let mut rows: Vec<(i64, usize)> = Vec::new();
        for (t, grid) in &tiles {
            match rows.last_mut() {
                Some((ty, n)) if *ty == t.ty => *n += grid.len(),
                _ => rows.push((t.ty, grid.len())),
            }
        }
        let rows = rows
            .into_iter()
            .map(|(_, n)| n)
            .filter(|&n| n > 0)
            .collect();
        geoff3d_core::allocator::release_freed_memory();
        let mut cloud = zeroed_fused_cloud(tiles.iter().map(|(_, g)| g.len()).sum());
        // Each tile's run of the output, in tile order; the tiles fill them in parallel.
        let mut rest = CloudParts::of(&mut cloud);
        let mut runs = Vec::with_capacity(tiles.len());
        for (_, grid) in &tiles {
            let (run, tail) = rest.split_at(grid.len());
            runs.push(run);
            rest = tail;
        }
        tiles
            .par_iter()
            .zip(runs)
            .for_each(|((_, grid), run)| grid.write_into(run));
        drop(tiles);
        geoff3d_core::allocator::release_freed_memory();
        (cloud, rows)
    }
}

/// Clouds one after the other (all with colours and confidence, as fusion makes them).
pub fn concat(parts: Vec<PointCloud>) -> PointCloud {
    let mut out = empty_fused_cloud(parts.iter().map(PointCloud::len).sum());
    for c in parts {
        out.points.extend(c.points);
        if let (Some(o), Some(c)) = (out.colors.as_mut(), c.colors) {
            o.extend(c);
        }
        if let (Some(o), Some(c)) = (out.confidence.as_mut(), c.confidence) {
            o.extend(c);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fuse::VoxelGrid;

    /// Points scattered over several tiles, with repeats in the same voxels.
    fn scattered(n: usize, seed: u64) -> Vec<Vec<FusedPoint>> {
        let mut s = seed;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..5)
            .map(|_| {
                (0..n)
                    .map(|_| {
                        let p = [next() * 400.0 - 150.0, next() * 300.0 - 100.0, next() * 2.0];
                        let rgb = [(next() * 255.0) as u8; 3];
                        (p, rgb, (next() * 4.0).round() as f32)
                    })
                    .collect()
            })
            .collect()
    }

    fn sorted(c: &PointCloud) -> Vec<String> {
        let mut v: Vec<String> = (0..c.len())
            .map(|i| {
                format!(
                    "{:?} {:?} {:?}",
                    c.points[i],
                    c.colors.as_ref().unwrap()[i],
                    c.confidence.as_ref().unwrap()[i].to_bits()
                )
            })
            .collect();
        v.sort();
        v
    }

    #[test]
    fn the_same_voxels_as_one_grid_in_tile_order() {
        for keep in [VoxelKeep::MostConfident, VoxelKeep::WeightedMean] {
            let views = scattered(20_000, 7);
            let mut one = VoxelGrid::new(0.5, keep);
            for p in views.iter().flatten() {
                one.add(p.0, p.1, p.2);
            }
            let mut tiled = TiledGrid::new(0.5, keep);
            tiled.add_views(&views[..2]);
            tiled.add_views(&views[2..]);
            assert_eq!(tiled.n_input(), one.n_input());
            let (a, b) = (one.into_cloud(), tiled.into_cloud());
            assert_eq!(sorted(&a), sorted(&b), "{keep:?}");
            let tiles: Vec<Tile> = b.points.iter().map(|p| tile_of(p, 0.5).unwrap()).collect();
            assert!(tiles.windows(2).all(|w| w[0] <= w[1]), "tile order");
            assert!(tiles.first() != tiles.last(), "several tiles");
        }
    }

    #[test]
    fn bands_concatenated_are_the_whole_grid_whatever_the_threads() {
        let views = scattered(10_000, 3);
        let whole = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let mut g = TiledGrid::new(0.25, VoxelKeep::MostConfident);
                g.add_views(&views);
                g.into_cloud()
            })
        };
        let a = whole(1);
        assert_eq!(a, whole(3));
        let rows: Vec<i64> = a.points.iter().map(|p| tile_row(p[1], 0.25)).collect();
        let (lo, hi) = (rows[0], *rows.last().unwrap() + 1);
        assert!(hi - lo >= 2);
        let mid = lo + 1;
        let bands = [(i64::MIN / 2, mid), (mid, i64::MAX / 2)].map(|(x, y)| {
            let mut g = TiledGrid::band(0.25, VoxelKeep::MostConfident, x, y);
            g.add_views(&views);
            g.into_cloud_and_rows()
        });
        // The rows: the runs of equal tile row in the cloud, the same fused whole or in bands.
        let mut g = TiledGrid::new(0.25, VoxelKeep::MostConfident);
        g.add_views(&views);
        let (_, whole_rows) = g.into_cloud_and_rows();
        let runs: Vec<usize> = rows.chunk_by(|x, y| x == y).map(<[i64]>::len).collect();
        assert_eq!(whole_rows, runs);
        let band_rows: Vec<usize> = bands.iter().flat_map(|b| b.1.clone()).collect();
        assert_eq!(band_rows, whole_rows);
        assert_eq!(concat(bands.map(|b| b.0).into()), a);
    }

    #[test]
    fn out_of_range_points_are_counted_not_fused() {
        let mut g = TiledGrid::new(1.0, VoxelKeep::MostConfident);
        g.add_views(&[vec![
            ([1e12, 0.0, 0.0], [0; 3], 1.0),
            ([f64::NAN, 0.0, 0.0], [0; 3], 1.0),
            ([1.0, 2.0, 3.0], [0; 3], 1.0),
        ]]);
        assert_eq!((g.n_input(), g.n_outside()), (1, 2));
        assert_eq!(g.into_cloud().len(), 1);
        assert_eq!(tile_row(f64::NAN, 1.0), 0);
        assert_eq!(tile_row(-1e30, 1.0), -TILE_ROWS);
    }
}
