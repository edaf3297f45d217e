//! The maps' grid: north-up cells of one size in the survey's UTM zone, with edges on whole
//! multiples of the cell size (so maps of the same area at the same resolution line up).

use crate::error::SlrfError;

/// More cells than this is a mistake (a resolution far below the data's, or stray points far
/// from the survey), not a map: 20,000 × 20,000.
pub const MAX_CELLS: usize = 400_000_000;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapGrid {
    /// Easting of the west edge, northing of the north edge (metres).
    pub west: f64,
    pub north: f64,
    pub cell: f64,
    pub width: usize,
    pub height: usize,
}

impl MapGrid {
    /// The smallest aligned grid holding every (easting, northing) of `points`.
    pub fn covering(points: &[[f64; 3]], cell: f64) -> Result<MapGrid, SlrfError> {
        if !(cell.is_finite() && cell > 0.0) {
            return Err(SlrfError::Setting(format!(
                "map resolution {cell} m must be positive"
            )));
        }
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in points {
            for a in 0..2 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        if !(lo[0].is_finite() && hi[0].is_finite() && lo[1].is_finite() && hi[1].is_finite()) {
            return Err(SlrfError::Run("no finite points to make a map from".into()));
        }
        let west = (lo[0] / cell).floor() * cell;
        let north = (hi[1] / cell).floor() * cell + cell;
        let width = ((hi[0] - west) / cell).floor() as usize + 1;
        let height = ((north - lo[1]) / cell).ceil().max(1.0) as usize;
        if width.saturating_mul(height) > MAX_CELLS {
            return Err(SlrfError::Setting(format!(
                "a {width} × {height} map at {cell} m cells ({:.0} × {:.0} m) is more than {MAX_CELLS} \
                 cells: choose a coarser --dsm-resolution",
                hi[0] - lo[0],
                hi[1] - lo[1]
            )));
        }
        Ok(MapGrid {
            west,
            north,
            cell,
            width,
            height,
        })
    }

    /// Column and row of the cell holding (easting, northing), if inside.
    pub fn cell_of(&self, e: f64, n: f64) -> Option<(usize, usize)> {
        let x = ((e - self.west) / self.cell).floor();
        let y = ((self.north - n) / self.cell).floor();
        (x >= 0.0 && y >= 0.0 && (x as usize) < self.width && (y as usize) < self.height)
            .then_some((x as usize, y as usize))
    }

    /// (easting, northing) of the centre of cell (x, y).
    pub fn centre(&self, x: usize, y: usize) -> (f64, f64) {
        (
            self.west + (x as f64 + 0.5) * self.cell,
            self.north - (y as f64 + 0.5) * self.cell,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_edges_are_multiples_of_the_cell_and_hold_every_point() {
        let pts = [
            [391_000.26, 4_990_000.9, 0.0],
            [391_010.0, 4_990_004.0, 0.0],
        ];
        let g = MapGrid::covering(&pts, 0.5).unwrap();
        assert_eq!((g.west, g.north), (391_000.0, 4_990_004.5));
        for p in pts {
            let (x, y) = g.cell_of(p[0], p[1]).expect("inside");
            let (e, n) = g.centre(x, y);
            assert!((e - p[0]).abs() <= 0.25 && (n - p[1]).abs() <= 0.25);
        }
        assert_eq!(g.cell_of(390_999.9, 4_990_001.0), None);
    }

    #[test]
    fn absurd_grids_are_refused() {
        let pts = [[0.0, 0.0, 0.0], [50_000.0, 50_000.0, 0.0]];
        let err = MapGrid::covering(&pts, 0.01).unwrap_err().to_string();
        assert!(err.contains("--dsm-resolution"), "{err}");
        assert!(MapGrid::covering(&pts, 0.0).is_err());
        assert!(MapGrid::covering(&[], 1.0).is_err());
    }
}
