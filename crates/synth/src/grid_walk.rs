//! 2-D digital differential analyser: the cells of a uniform XY grid that a 3-D ray crosses,
//! in order along the ray, with the ray parameter where it enters and leaves each one.

use geoff3d_core::Vec3;

/// A uniform grid of `nx × ny` square cells of side `cell` whose corner is (`x0`, `y0`).
#[derive(Clone, Copy, Debug)]
pub struct GridSpec {
    pub x0: f64,
    pub y0: f64,
    pub cell: f64,
    pub nx: usize,
    pub ny: usize,
}

impl GridSpec {
    pub fn x1(&self) -> f64 {
        self.x0 + self.cell * self.nx as f64
    }

    pub fn y1(&self) -> f64 {
        self.y0 + self.cell * self.ny as f64
    }

    /// Range of cell indices (inclusive) overlapped by the XY box [lo, hi], clamped to the grid.
    pub fn cells_of_box(&self, lo: [f64; 2], hi: [f64; 2]) -> Option<(usize, usize, usize, usize)> {
        let ix0 = ((lo[0] - self.x0) / self.cell).floor();
        let iy0 = ((lo[1] - self.y0) / self.cell).floor();
        let ix1 = ((hi[0] - self.x0) / self.cell).floor();
        let iy1 = ((hi[1] - self.y0) / self.cell).floor();
        if ix1 < 0.0 || iy1 < 0.0 || ix0 >= self.nx as f64 || iy0 >= self.ny as f64 {
            return None;
        }
        let clamp = |v: f64, n: usize| (v.max(0.0) as usize).min(n - 1);
        Some((
            clamp(ix0, self.nx),
            clamp(iy0, self.ny),
            clamp(ix1, self.nx),
            clamp(iy1, self.ny),
        ))
    }

    /// Visit the cells crossed by `o + t·d` for t in [t0, t1] (clipped to the grid), in order.
    /// `visit(ix, iy, t_in, t_out)` returns false to stop the walk.
    pub fn walk(
        &self,
        o: &Vec3,
        d: &Vec3,
        t0: f64,
        t1: f64,
        mut visit: impl FnMut(usize, usize, f64, f64) -> bool,
    ) {
        // Clip the parameter range to the grid's XY slab.
        let (mut ta, mut tb) = (t0, t1);
        for (oc, dc, lo, hi) in [
            (o.x, d.x, self.x0, self.x1()),
            (o.y, d.y, self.y0, self.y1()),
        ] {
            if dc.abs() < 1e-300 {
                if oc < lo || oc > hi {
                    return;
                }
            } else {
                let (mut u, mut v) = ((lo - oc) / dc, (hi - oc) / dc);
                if u > v {
                    std::mem::swap(&mut u, &mut v);
                }
                ta = ta.max(u);
                tb = tb.min(v);
            }
        }
        if ta.is_nan() || tb.is_nan() || ta > tb {
            return;
        }
        let start_x = o.x + d.x * ta;
        let start_y = o.y + d.y * ta;
        let mut ix = (((start_x - self.x0) / self.cell).floor().max(0.0) as usize).min(self.nx - 1);
        let mut iy = (((start_y - self.y0) / self.cell).floor().max(0.0) as usize).min(self.ny - 1);
        let axis = |dc: f64, oc: f64, origin: f64, i: usize| -> (i64, f64, f64) {
            if dc > 0.0 {
                let next = origin + (i as f64 + 1.0) * self.cell;
                (1, (next - oc) / dc, self.cell / dc)
            } else if dc < 0.0 {
                let next = origin + i as f64 * self.cell;
                (-1, (next - oc) / dc, -self.cell / dc)
            } else {
                (0, f64::INFINITY, f64::INFINITY)
            }
        };
        let (sx, mut tx, dtx) = axis(d.x, o.x, self.x0, ix);
        let (sy, mut ty, dty) = axis(d.y, o.y, self.y0, iy);
        let mut t_in = ta;
        loop {
            let t_out = tx.min(ty).min(tb);
            if !visit(ix, iy, t_in, t_out) || t_out >= tb {
                return;
            }
            t_in = t_out;
            if tx < ty {
                let n = ix as i64 + sx;
                if n < 0 || n >= self.nx as i64 {
                    return;
                }
                ix = n as usize;
                tx += dtx;
            } else {
                let n = iy as i64 + sy;
                if n < 0 || n >= self.ny as i64 {
                    return;
                }
                iy = n as usize;
                ty += dty;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn walk_visits_contiguous_cells_in_order() {
        let g = GridSpec {
            x0: 0.0,
            y0: 0.0,
            cell: 1.0,
            nx: 10,
            ny: 10,
        };
        let o = Vec3::new(-1.0, 0.5, 10.0);
        let d = Vec3::new(1.0, 0.37, -0.1);
        let mut cells = Vec::new();
        let mut last_t = f64::NEG_INFINITY;
        g.walk(&o, &d, 0.0, f64::INFINITY, |ix, iy, a, b| {
            assert!(a <= b + 1e-12 && a >= last_t - 1e-12);
            // The midpoint of the visited parameter range lies in the visited cell.
            let m = o + d * (0.5 * (a + b));
            assert!(m.x >= ix as f64 - 1e-9 && m.x <= ix as f64 + 1.0 + 1e-9);
            assert!(m.y >= iy as f64 - 1e-9 && m.y <= iy as f64 + 1.0 + 1e-9);
            last_t = b;
            cells.push((ix, iy));
            true
        });
        assert_eq!(cells.first(), Some(&(0, 0)));
        for w in cells.windows(2) {
            let step =
                (w[1].0 as i64 - w[0].0 as i64).abs() + (w[1].1 as i64 - w[0].1 as i64).abs();
            assert_eq!(step, 1);
        }
        assert_eq!(cells.last().unwrap().0, 9);
        // A ray that misses the grid visits nothing.
        let mut n = 0;
        g.walk(
            &Vec3::new(-5.0, -5.0, 0.0),
            &Vec3::new(-1.0, 0.0, 0.0),
            0.0,
            100.0,
            |_, _, _, _| {
                n += 1;
                true
            },
        );
        assert_eq!(n, 0);
        assert_eq!(g.cells_of_box([-3.0, 2.5], [4.2, 30.0]), Some((0, 2, 4, 9)));
    }
}
