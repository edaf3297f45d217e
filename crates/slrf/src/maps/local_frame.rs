//! From the maps' UTM grid back to the run's local ENU frame, fast enough for every cell of an
//! orthophoto. A point at (easting, northing, ellipsoidal height h) is exactly
//! `A(e, n) + h·N(e, n)` in ENU (the ECEF point moves along the ellipsoid normal with h, and
//! ENU is affine in ECEF); A and N are smooth in (e, n), so they are computed exactly on a
//! lattice of nodes every few cells and interpolated bilinearly in between (micrometre
//! error at the grid sizes of maps).

use super::grid::MapGrid;
use geoff3d_core::utm::{from_utm, Utm, UtmZone};
use geoff3d_core::{EnuFrame, Geodetic, Vec3};

/// Cells between lattice nodes.
const STEP: usize = 8;

pub struct LocalFrame {
    grid: MapGrid,
    /// Nodes per row.
    across: usize,
    /// Per node: ENU of (e, n, 0) and the ENU change per metre of height.
    base: Vec<Vec3>,
    normal: Vec<Vec3>,
}

impl LocalFrame {
    pub fn new(grid: &MapGrid, zone: UtmZone, origin: Geodetic) -> Self {
        let frame = EnuFrame::new(origin);
        let across = grid.width / STEP + 2;
        let down = grid.height / STEP + 2;
        let mut base = Vec::with_capacity(across * down);
        let mut normal = Vec::with_capacity(across * down);
        for j in 0..down {
            for i in 0..across {
                let utm = Utm {
                    zone,
                    easting: grid.west + (i * STEP) as f64 * grid.cell,
                    northing: grid.north - (j * STEP) as f64 * grid.cell,
                };
                let g0 = from_utm(&utm, 0.0);
                let a = frame.geodetic_to_enu(&g0);
                let b = frame.geodetic_to_enu(&Geodetic { h: 1.0, ..g0 });
                base.push(a);
                normal.push(b - a);
            }
        }
        LocalFrame {
            grid: *grid,
            across,
            base,
            normal,
        }
    }

    /// ENU of the point at fractional cell coordinates (x, y) (cell centres at +0.5) and
    /// ellipsoidal height `h`.
    pub fn at(&self, x: f64, y: f64, h: f64) -> Vec3 {
        let (fx, fy) = (x / STEP as f64, y / STEP as f64);
        let (i, j) = (
            (fx.floor().max(0.0) as usize).min(self.across - 2),
            (fy.floor().max(0.0) as usize).min(self.base.len() / self.across - 2),
        );
        let (tx, ty) = (fx - i as f64, fy - j as f64);
        let lerp = |v: &[Vec3]| {
            let n = |di: usize, dj: usize| v[(j + dj) * self.across + i + di];
            (n(0, 0) * (1.0 - tx) + n(1, 0) * tx) * (1.0 - ty)
                + (n(0, 1) * (1.0 - tx) + n(1, 1) * tx) * ty
        };
        lerp(&self.base) + lerp(&self.normal) * h
    }

    /// Cell coordinates per ENU metre near (x, y) at height h: the inverse of the local 2 × 2
    /// Jacobian of (cell x, cell y) → (east, north), as rows.
    pub fn cells_per_metre(&self, x: f64, y: f64, h: f64) -> [[f64; 2]; 2] {
        let p = self.at(x, y, h);
        let dx = self.at(x + 1.0, y, h) - p;
        let dy = self.at(x, y + 1.0, h) - p;
        let det = dx.x * dy.y - dy.x * dx.y;
        [[dy.y / det, -dy.x / det], [-dx.y / det, dx.x / det]]
    }

    pub fn grid(&self) -> &MapGrid {
        &self.grid
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geoff3d_core::utm::to_utm_in_zone;

    #[test]
    fn interpolated_points_match_the_exact_conversion() {
        let origin = Geodetic::new(45.03, 7.62, 250.0);
        let zone = UtmZone::for_position(origin.lat, origin.lon);
        let o = to_utm_in_zone(&origin, zone);
        let grid = MapGrid {
            west: o.easting - 400.0,
            north: o.northing + 300.0,
            cell: 0.7,
            width: 1100,
            height: 900,
        };
        let lf = LocalFrame::new(&grid, zone, origin);
        let frame = EnuFrame::new(origin);
        for (x, y, h) in [
            (0.5, 0.5, 240.0),
            (563.3, 411.9, 310.0),
            (1099.5, 899.5, 250.0),
        ] {
            let utm = Utm {
                zone,
                easting: grid.west + x * grid.cell,
                northing: grid.north - y * grid.cell,
            };
            let exact = frame.geodetic_to_enu(&from_utm(&utm, h));
            let got = lf.at(x, y, h);
            assert!((got - exact).norm() < 1e-5, "{x} {y}: {got} vs {exact}");
            // One cell east is one cell size along the grid's easting axis in ENU.
            let m = lf.cells_per_metre(x, y, h);
            let step = lf.at(x + 1.0, y, h) - got;
            let back = [
                m[0][0] * step.x + m[0][1] * step.y,
                m[1][0] * step.x + m[1][1] * step.y,
            ];
            assert!(
                (back[0] - 1.0).abs() < 1e-6 && back[1].abs() < 1e-6,
                "{back:?}"
            );
        }
    }
}
