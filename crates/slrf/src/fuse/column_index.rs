//! The voxels of one ground tile, found through an index laid out by column: a voxel's home
//! slot is in its (x, y) column's block of slots, at its height modulo the block size, and it
//! lies within [`WINDOW`] slots of its home. The points of a view arrive along image rows,
//! which sweep neighbouring columns, so successive lookups touch neighbouring slots (a hash
//! map scatters them over the whole table, one cache miss each). A voxel whose window is full
//! (a tall column, or a part of the tile filled before the table grew) goes to an overflow
//! hash map, so no lookup scans more than a window whatever the points. Cells keep insertion
//! order, as in [`super::VoxelGrid`].

use super::{Cell, CloudParts, VoxelKeep};
use geoff3d_core::hash::IntegerHasher;
use std::collections::HashMap;
use std::hash::BuildHasherDefault;

/// A voxel within its tile: `col` = local y · tile edge + local x, `z` = the voxel's height index.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LocalVoxel {
    pub col: u32,
    pub z: i32,
}

/// A slot: the voxel it holds (`col == EMPTY`: none) and its cell.
#[derive(Clone, Copy)]
struct Slot {
    col: u32,
    z: i32,
    cell: u32,
}

const EMPTY: u32 = u32::MAX;

const EMPTY_SLOT: Slot = Slot {
    col: EMPTY,
    z: 0,
    cell: 0,
};

/// The table grows (doubling the slots of every column) when the voxels outnumber this share
/// of its slots.
const MAX_LOAD: f64 = 0.5;

/// Slots from its home within which a voxel is kept in the table.
const WINDOW: usize = 16;

/// log2 of the slots per column a tile starts with: four, as a surface seen from above fills
/// a few voxels per column; a dense tile then grows twice fewer (each growth moves every
/// voxel), a sparse one holds 12 bytes × 4 per column (768 KB for a tile of 128 × 128).
const INITIAL_DEPTH_BITS: u32 = 2;

type Overflow = HashMap<u64, u32, BuildHasherDefault<IntegerHasher>>;

fn overflow_key(v: LocalVoxel) -> u64 {
    (u64::from(v.col) << 32) | u64::from(v.z as u32)
}

/// Where a voxel is, or where it goes.
enum Place {
    Slot(usize),
    Overflow,
}

/// One tile's voxels.
pub struct TileGrid {
    keep: VoxelKeep,
    /// log2 of the columns of a tile.
    column_bits: u32,
    /// log2 of the slots per column.
    depth_bits: u32,
    slots: Vec<Slot>,
    overflow: Overflow,
    cells: Vec<Cell>,
    n_in: u64,
}

impl TileGrid {
    /// A tile of `2^column_bits` columns.
    pub fn new(keep: VoxelKeep, column_bits: u32) -> Self {
        TileGrid {
            keep,
            column_bits,
            depth_bits: INITIAL_DEPTH_BITS,
            slots: vec![EMPTY_SLOT; 1 << (column_bits + INITIAL_DEPTH_BITS)],
            overflow: Overflow::default(),
            cells: Vec::new(),
            n_in: 0,
        }
    }

    /// Points offered so far.
    pub fn n_input(&self) -> u64 {
        self.n_in
    }

    pub fn len(&self) -> usize {
        self.cells.len()
    }

    fn home(&self, v: LocalVoxel) -> usize {
        let within = (v.z as u32) & ((1 << self.depth_bits) - 1);
        ((v.col << self.depth_bits) | within) as usize
    }

    /// The slot holding `v` or the empty slot where it goes, within its window; `Overflow`
    /// when the window is full without it (then it is in the overflow map or goes there:
    /// slots are never emptied, so a voxel sent there never finds room in its window later).
    fn find(&self, v: LocalVoxel) -> Place {
        let mask = self.slots.len() - 1;
        let mut i = self.home(v);
        for _ in 0..WINDOW.min(self.slots.len()) {
            let s = self.slots[i];
            if s.col == EMPTY || (s.col == v.col && s.z == v.z) {
                return Place::Slot(i);
            }
            i = (i + 1) & mask;
        }
        Place::Overflow
    }

    /// Add one point of voxel `v` (whose `col` is below the tile's column count).
    pub fn add(&mut self, v: LocalVoxel, p: &[f64; 3], rgb: [u8; 3], conf: f32) {
        debug_assert!(v.col < 1 << self.column_bits);
        self.n_in += 1;
        let next = self.cells.len();
        let cell = match self.find(v) {
            Place::Slot(i) if self.slots[i].col != EMPTY => Some(self.slots[i].cell),
            Place::Slot(i) => {
                self.slots[i] = Slot {
                    col: v.col,
                    z: v.z,
                    cell: cell_index(next),
                };
                None
            }
            Place::Overflow => match self.overflow.entry(overflow_key(v)) {
                std::collections::hash_map::Entry::Occupied(e) => Some(*e.get()),
                std::collections::hash_map::Entry::Vacant(e) => {
                    e.insert(cell_index(next));
                    None
                }
            },
        };
        match cell {
            Some(c) => self.cells[c as usize].merge(self.keep, p, rgb, conf),
            None => {
                self.cells.push(Cell::new(p, rgb, conf));
                if self.cells.len() as f64 > MAX_LOAD * self.slots.len() as f64 {
                    self.grow();
                }
            }
        }
    }

    /// Puts a voxel known to be absent into the table or the overflow map.
    fn place(&mut self, v: LocalVoxel, cell: u32) {
        match self.find(v) {
            Place::Slot(i) => {
                self.slots[i] = Slot {
                    col: v.col,
                    z: v.z,
                    cell,
                }
            }
            Place::Overflow => {
                self.overflow.insert(overflow_key(v), cell);
            }
        }
    }

    /// Twice the slots per column; every voxel goes to its new home (or overflows again).
    fn grow(&mut self) {
        let old = std::mem::take(&mut self.slots);
        let spilled = std::mem::take(&mut self.overflow);
        self.depth_bits += 1;
        self.slots = vec![EMPTY_SLOT; old.len() * 2];
        for s in old.into_iter().filter(|s| s.col != EMPTY) {
            self.place(LocalVoxel { col: s.col, z: s.z }, s.cell);
        }
        for (k, cell) in spilled {
            let v = LocalVoxel {
                col: (k >> 32) as u32,
                z: k as u32 as i32,
            };
            self.place(v, cell);
        }
    }

    /// Frees the index (the tile takes no more points, its cells stay).
    pub fn seal(&mut self) {
        self.slots = Vec::new();
        self.overflow = Overflow::default();
    }

    /// Writes the tile's points, in first-touched order, into `out` (room for [`Self::len`]).
    pub(crate) fn write_into(&self, out: CloudParts<'_>) {
        out.write(&self.cells);
    }
}

fn cell_index(n: usize) -> u32 {
    u32::try_from(n).expect("fewer than 2^32 voxels in a tile")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fuse::{zeroed_fused_cloud, VoxelGrid};

    #[test]
    fn the_same_cells_as_the_hash_grid_through_every_growth() {
        // 16 × 16 columns of 1 m voxels, most 4 voxels tall, one in 16 up to 300 (they fill
        // their windows and overflow); the table grows several times.
        let mut s = 11u64;
        let mut next = |n: u64| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 33) % n
        };
        for keep in [VoxelKeep::MostConfident, VoxelKeep::WeightedMean] {
            let mut tile = TileGrid::new(keep, 8);
            let mut grid = VoxelGrid::new(1.0, keep);
            for _ in 0..40_000 {
                let (x, y) = (next(16), next(16));
                let z = next(if x == 3 { 300 } else { 4 }) as i64 - 2;
                let p = [x as f64 + 0.5, y as f64 + 0.25, z as f64 + 0.75];
                let rgb = [next(256) as u8, 7, 9];
                let conf = next(5) as f32;
                tile.add(
                    LocalVoxel {
                        col: (y * 16 + x) as u32,
                        z: z as i32,
                    },
                    &p,
                    rgb,
                    conf,
                );
                grid.add(p, rgb, conf);
            }
            assert!(tile.depth_bits >= INITIAL_DEPTH_BITS + 2, "grew");
            assert!(!tile.overflow.is_empty(), "tall columns overflowed");
            assert_eq!(tile.n_input(), grid.n_input());
            tile.seal();
            let mut a = zeroed_fused_cloud(tile.len());
            tile.write_into(CloudParts::of(&mut a));
            assert_eq!(a, grid.into_cloud(), "{keep:?}");
        }
    }
}
