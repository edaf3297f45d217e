//! Streaming voxel fusion (SPEC-SLRF §7): chunks arrive one at a time and their points go
//! into a sparse voxel grid; memory grows with the voxels occupied (the output), never with the
//! number of input pixels.

use geoff3d_core::hash::IntegerHasher;
use geoff3d_io::ply::PointCloud;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::hash::BuildHasherDefault;

mod column_index;
pub mod tiles;

/// What a voxel keeps of the points that fall into it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum VoxelKeep {
    /// The most confident point (first one on ties), with its colour.
    #[default]
    MostConfident,
    /// The confidence-weighted mean position and colour; confidence = the highest seen.
    WeightedMean,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FusionSettings {
    /// Voxel edge in metres; `None` = automatic (2× the median ground sampling distance).
    pub voxel: Option<f64>,
    pub keep: VoxelKeep,
    /// Random cap on the output (previews); `None` = no cap.
    pub max_points: Option<usize>,
}

impl Default for FusionSettings {
    fn default() -> Self {
        FusionSettings {
            voxel: Some(0.05),
            keep: VoxelKeep::MostConfident,
            max_points: None,
        }
    }
}

type KeyMap = HashMap<u64, u32, BuildHasherDefault<IntegerHasher>>;

/// One voxel's state, 32 bytes: positions in f32 are exact to < 1 mm within 8 km of the scene
/// origin (DESIGN.md: point maps are f32 relative to the origin), which keeps large surveys
/// in memory.
#[derive(Clone, Copy, Debug)]
struct Cell {
    /// The best point, or the running weighted mean.
    p: [f32; 3],
    rgb: [f32; 3],
    /// Sum of the weights (weighted mean).
    w: f32,
    conf: f32,
}

impl Cell {
    fn new(p: &[f64; 3], rgb: [u8; 3], conf: f32) -> Cell {
        Cell {
            p: p.map(|x| x as f32),
            rgb: rgb.map(|c| c as f32),
            w: conf.max(1e-6),
            conf,
        }
    }

    /// A further point in this voxel, by the keep rule.
    fn merge(&mut self, keep: VoxelKeep, p: &[f64; 3], rgb: [u8; 3], conf: f32) {
        match keep {
            VoxelKeep::MostConfident => {
                if conf > self.conf {
                    *self = Cell::new(p, rgb, conf);
                }
            }
            VoxelKeep::WeightedMean => {
                let w = conf.max(1e-6);
                // Running mean in f64: p ← p + w/(W + w)·(x − p).
                let total = self.w as f64 + w as f64;
                let f = w as f64 / total;
                for k in 0..3 {
                    self.p[k] = (self.p[k] as f64 + f * (p[k] - self.p[k] as f64)) as f32;
                    let c = rgb[k] as f32 as f64;
                    self.rgb[k] = (self.rgb[k] as f64 + f * (c - self.rgb[k] as f64)) as f32;
                }
                self.w = total as f32;
                self.conf = self.conf.max(conf);
            }
        }
    }
}

/// A run of a fused cloud's points (positions, colours, confidence) to fill with cells.
pub(crate) struct CloudParts<'a> {
    points: &'a mut [[f64; 3]],
    colors: &'a mut [[u8; 3]],
    confidence: &'a mut [f32],
}

impl<'a> CloudParts<'a> {
    /// Every point of a cloud with colours and confidence ([`zeroed_fused_cloud`]).
    pub(crate) fn of(cloud: &'a mut PointCloud) -> Self {
        let (Some(colors), Some(confidence)) = (cloud.colors.as_mut(), cloud.confidence.as_mut())
        else {
            unreachable!("fused clouds carry colours and confidence");
        };
        CloudParts {
            points: &mut cloud.points,
            colors,
            confidence,
        }
    }

    /// The first `n` points and the rest.
    pub(crate) fn split_at(self, n: usize) -> (Self, Self) {
        let (p0, p1) = self.points.split_at_mut(n);
        let (c0, c1) = self.colors.split_at_mut(n);
        let (f0, f1) = self.confidence.split_at_mut(n);
        (
            CloudParts {
                points: p0,
                colors: c0,
                confidence: f0,
            },
            CloudParts {
                points: p1,
                colors: c1,
                confidence: f1,
            },
        )
    }

    /// Writes `cells`, in their order, as these points (as many as there are cells).
    fn write(self, cells: &[Cell]) {
        debug_assert_eq!(cells.len(), self.points.len());
        for (k, c) in cells.iter().enumerate() {
            self.points[k] = c.p.map(|x| x as f64);
            self.colors[k] = c.rgb.map(|x| x.round().clamp(0.0, 255.0) as u8);
            self.confidence[k] = c.conf;
        }
    }
}

/// The sparse grid. Points are given in the scene frame; cells keep insertion order, so the
/// output order depends only on the input order.
pub struct VoxelGrid {
    voxel: f64,
    keep: VoxelKeep,
    index: KeyMap,
    cells: Vec<Cell>,
    n_in: u64,
}

/// Voxels on each side of the origin the grid holds, per axis (±52 km at 5 cm).
pub const VOXEL_RANGE: i64 = 1 << 20;

/// The integer voxel coordinate of a point, when it is within the grid's range.
pub fn voxel_index(p: &[f64; 3], voxel: f64) -> Option<[i64; 3]> {
    let mut out = [0i64; 3];
    for (o, &c) in out.iter_mut().zip(p) {
        let i = floor_in_range(c / voxel)?;
        if i.abs() >= VOXEL_RANGE {
            return None;
        }
        *o = i;
    }
    Some(out)
}

/// `x.floor()` as an integer for |x| < 2^52 (`None` beyond, or for NaN). The same value as
/// `floor`, which the portable x86-64 target calls as a library function: this is the
/// fusion's innermost operation, three times per point.
fn floor_in_range(x: f64) -> Option<i64> {
    if !(x.abs() < (1u64 << 52) as f64) {
        return None;
    }
    let t = x as i64; // truncation toward zero, exact in this range
    Some(if (t as f64) > x { t - 1 } else { t })
}

/// Pack a voxel coordinate into a key (21 bits per axis).
fn key(p: &[f64; 3], voxel: f64) -> Option<u64> {
    let i = voxel_index(p, voxel)?;
    Some(i.iter().fold(0u64, |k, &c| {
        (k << 21) | ((c + VOXEL_RANGE) as u64 & ((1 << 21) - 1))
    }))
}

impl VoxelGrid {
    pub fn new(voxel: f64, keep: VoxelKeep) -> Self {
        VoxelGrid {
            voxel,
            keep,
            index: KeyMap::default(),
            cells: Vec::new(),
            n_in: 0,
        }
    }

    pub fn voxel(&self) -> f64 {
        self.voxel
    }

    /// Points offered so far.
    pub fn n_input(&self) -> u64 {
        self.n_in
    }

    pub fn len(&self) -> usize {
        self.cells.len()
    }

    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// Add one point; returns false when it is outside the grid's range (not fused).
    pub fn add(&mut self, p: [f64; 3], rgb: [u8; 3], conf: f32) -> bool {
        self.n_in += 1;
        let Some(k) = key(&p, self.voxel) else {
            return false;
        };
        // One hash lookup whether the voxel is new or not.
        match self.index.entry(k) {
            std::collections::hash_map::Entry::Vacant(e) => {
                e.insert(self.cells.len() as u32);
                self.cells.push(Cell::new(&p, rgb, conf));
            }
            std::collections::hash_map::Entry::Occupied(e) => {
                self.cells[*e.get() as usize].merge(self.keep, &p, rgb, conf);
            }
        }
        true
    }

    /// The fused cloud, one point per occupied voxel in first-touched order (the index goes
    /// before the cloud is allocated).
    pub fn into_cloud(self) -> PointCloud {
        let VoxelGrid { index, cells, .. } = self;
        drop(index);
        let mut cloud = zeroed_fused_cloud(cells.len());
        CloudParts::of(&mut cloud).write(&cells);
        cloud
    }
}

/// An empty cloud with colours and confidence, with room for `n` points.
pub fn empty_fused_cloud(n: usize) -> PointCloud {
    PointCloud {
        points: Vec::with_capacity(n),
        colors: Some(Vec::with_capacity(n)),
        confidence: Some(Vec::with_capacity(n)),
        normals: None,
    }
}

/// A cloud of `n` points with colours and confidence, all zero, to be filled through
/// [`CloudParts`] (zeroed memory comes from the kernel as it is touched: no pass to clear it).
pub(crate) fn zeroed_fused_cloud(n: usize) -> PointCloud {
    PointCloud {
        points: vec![[0.0; 3]; n],
        colors: Some(vec![[0; 3]; n]),
        confidence: Some(vec![0.0; n]),
        normals: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn floor_in_range_is_floor(x in -1e15f64..1e15, scale in prop::sample::select(vec![1.0, 1e-3, 1e-9, 1e3])) {
            let x = x * scale;
            let want = (x.abs() < (1u64 << 52) as f64).then(|| x.floor() as i64);
            prop_assert_eq!(floor_in_range(x), want);
        }
    }

    #[test]
    fn floor_in_range_at_the_edges() {
        let edges = [
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.5,
            -0.5,
            1e-300,
            -1e-300,
            4503599627370495.5,
            -4503599627370495.5,
        ];
        for x in edges {
            assert_eq!(floor_in_range(x), Some(x.floor() as i64), "{x}");
        }
        for x in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e16, -1e16] {
            assert_eq!(floor_in_range(x), None, "{x}");
        }
        let below = f64::from_bits(1.0f64.to_bits() - 1);
        assert_eq!(floor_in_range(below), Some(0));
        assert_eq!(floor_in_range(-below), Some(-1));
    }

    #[test]
    fn one_point_per_voxel_keeping_the_most_confident() {
        let mut g = VoxelGrid::new(0.05, VoxelKeep::MostConfident);
        g.add([0.01, 0.01, 0.01], [10, 10, 10], 0.5);
        g.add([0.02, 0.03, 0.04], [20, 20, 20], 0.9);
        g.add([0.02, 0.03, 0.04], [30, 30, 30], 0.9); // tie: first kept
        g.add([-0.01, 0.0, 0.0], [40, 40, 40], 0.1); // next voxel (floor)
        assert_eq!(g.len(), 2);
        let c = g.into_cloud();
        assert_eq!(
            c.points[0],
            [0.02f32 as f64, 0.03f32 as f64, 0.04f32 as f64]
        );
        assert_eq!(c.colors.as_ref().unwrap()[0], [20, 20, 20]);
        assert_eq!(c.confidence.as_ref().unwrap()[1], 0.1);
    }

    #[test]
    fn weighted_mean_and_out_of_range() {
        let mut g = VoxelGrid::new(1.0, VoxelKeep::WeightedMean);
        g.add([0.2, 0.2, 0.2], [0, 0, 0], 1.0);
        g.add([0.8, 0.8, 0.8], [255, 255, 255], 3.0);
        assert!(!g.add([1e12, 0.0, 0.0], [0, 0, 0], 1.0));
        assert!(!g.add([f64::NAN, 0.0, 0.0], [0, 0, 0], 1.0));
        let c = g.into_cloud();
        assert_eq!(c.len(), 1);
        assert!((c.points[0][0] - 0.65).abs() < 1e-6);
        assert_eq!(c.colors.unwrap()[0], [191, 191, 191]);
    }

    #[test]
    fn voxels_are_distinct_across_axes() {
        let mut g = VoxelGrid::new(1.0, VoxelKeep::MostConfident);
        for p in [
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [-1.0, 0.0, 0.0],
        ] {
            g.add(p, [0, 0, 0], 1.0);
        }
        assert_eq!(g.len(), 4);
    }
}
