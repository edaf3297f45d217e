//! The digital surface model: per cell the height of the highest fused point, then the small
//! enclosed holes filled (`holes`).

use super::grid::MapGrid;
use super::holes::{fill_small_holes, HoleFill};

/// Nodata value of the DSM (GDAL_NODATA), far below any terrain.
pub const NODATA: f32 = -9999.0;

/// A grid of no heights yet.
pub fn empty(grid: &MapGrid) -> Vec<f32> {
    vec![NODATA; grid.width * grid.height]
}

/// Raises each cell of `top` to the highest z of `points` (x, y in the grid's CRS) in it.
/// Order-independent, so the result does not depend on how the cloud is given.
pub fn raise<'a>(top: &mut [f32], points: impl Iterator<Item = &'a [f64; 3]>, grid: &MapGrid) {
    for p in points {
        if let Some((x, y)) = grid.cell_of(p[0], p[1]) {
            let cell = &mut top[y * grid.width + x];
            let z = p[2] as f32;
            if *cell == NODATA || z > *cell {
                *cell = z;
            }
        }
    }
}

/// Highest z per cell of `points`.
pub fn highest_points(points: &[[f64; 3]], grid: &MapGrid) -> Vec<f32> {
    let mut top = empty(grid);
    raise(&mut top, points.iter(), grid);
    top
}

/// Fills the small enclosed holes (up to `max_hole_cells`) of a grid of highest points.
pub fn fill(values: &mut [f32], grid: &MapGrid, max_hole_cells: usize) -> HoleFill {
    fill_small_holes(values, grid.width, NODATA, max_hole_cells)
}

/// The DSM of `points` on `grid` with holes of up to `max_hole_cells` filled.
pub fn surface(points: &[[f64; 3]], grid: &MapGrid, max_hole_cells: usize) -> (Vec<f32>, HoleFill) {
    let mut values = highest_points(points, grid);
    let fill = fill(&mut values, grid, max_hole_cells);
    (values, fill)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_cell_holds_its_highest_point() {
        let grid = MapGrid {
            west: 0.0,
            north: 2.0,
            cell: 1.0,
            width: 2,
            height: 2,
        };
        let pts = [
            [0.2, 1.5, 4.0],
            [0.7, 1.1, 9.0],
            [1.5, 0.5, -2.0],
            [5.0, 5.0, 100.0],
        ];
        assert_eq!(highest_points(&pts, &grid), vec![9.0, NODATA, NODATA, -2.0]);
    }
}
