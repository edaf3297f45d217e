//! Filling the small holes of a raster: a hole is a 4-connected region of nodata cells that
//! does not touch the raster's edge (the outside of the survey does) and has at most
//! `max_cells` cells. Its cells get the inverse-distance-weighted (power 2) mean of the valid
//! cells bordering it; larger gaps stay nodata, as a surface there would be invented.

/// What the filling did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct HoleFill {
    pub holes_filled: usize,
    pub cells_filled: usize,
    /// Enclosed holes left as nodata because they are larger than the limit.
    pub holes_left: usize,
}

/// Fill the small holes of `values` (row-major, `width` wide) in place.
pub fn fill_small_holes(
    values: &mut [f32],
    width: usize,
    nodata: f32,
    max_cells: usize,
) -> HoleFill {
    let height = values.len() / width.max(1);
    let mut seen = vec![false; values.len()];
    let mut report = HoleFill::default();
    let mut stack = Vec::new();
    let mut cells = Vec::new();
    for start in 0..values.len() {
        if seen[start] || values[start] != nodata {
            continue;
        }
        // Flood the whole region (to know its size and whether it reaches the edge), keeping
        // its cells only while it is small enough to fill.
        let (mut size, mut edge) = (0usize, false);
        cells.clear();
        seen[start] = true;
        stack.push(start);
        while let Some(i) = stack.pop() {
            size += 1;
            if size <= max_cells {
                cells.push(i);
            }
            let (x, y) = (i % width, i / width);
            edge |= x == 0 || y == 0 || x + 1 == width || y + 1 == height;
            for j in neighbours(x, y, width, height).into_iter().flatten() {
                if !seen[j] && values[j] == nodata {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
        if edge {
            continue;
        }
        if size > max_cells {
            report.holes_left += 1;
            continue;
        }
        let mut border: Vec<usize> = cells
            .iter()
            .flat_map(|&i| neighbours(i % width, i / width, width, height))
            .flatten()
            .filter(|&j| values[j] != nodata)
            .collect();
        border.sort_unstable();
        border.dedup();
        for &i in &cells {
            let (x, y) = ((i % width) as f64, (i / width) as f64);
            let (mut sum, mut weights) = (0f64, 0f64);
            for &j in &border {
                let (dx, dy) = ((j % width) as f64 - x, (j / width) as f64 - y);
                let w = 1.0 / (dx * dx + dy * dy);
                sum += w * values[j] as f64;
                weights += w;
            }
            values[i] = (sum / weights) as f32;
        }
        report.holes_filled += 1;
        report.cells_filled += cells.len();
    }
    report
}

/// The 4-neighbours of (x, y) inside the raster, as indices.
fn neighbours(x: usize, y: usize, width: usize, height: usize) -> [Option<usize>; 4] {
    let i = y * width + x;
    [
        (x > 0).then(|| i - 1),
        (x + 1 < width).then(|| i + 1),
        (y > 0).then(|| i - width),
        (y + 1 < height).then(|| i + width),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    const N: f32 = -9999.0;

    #[test]
    fn enclosed_small_holes_are_interpolated_edge_regions_and_large_holes_are_not() {
        #[rustfmt::skip]
        let mut v = vec![
            N,   N,   1.0, 1.0, 1.0, 1.0, 1.0,
            N,   1.0, 1.0, N,   1.0, 1.0, 1.0,
            1.0, 1.0, 1.0, 1.0, 1.0, N,   N,
            1.0, 1.0, 1.0, 1.0, 1.0, N,   N,
            3.0, N,   N,   N,   3.0, 1.0, 1.0,
            3.0, 3.0, 3.0, 3.0, 3.0, 1.0, 1.0,
        ];
        let report = fill_small_holes(&mut v, 7, N, 2);
        assert_eq!(
            report,
            HoleFill {
                holes_filled: 1,
                cells_filled: 1,
                holes_left: 1
            }
        );
        assert_eq!(v[9], 1.0, "a hole among equal heights takes that height");
        assert_eq!(&v[29..32], &[N, N, N], "3 cells > limit 2");
        assert_eq!(v[0], N, "touches the edge");
        assert_eq!(v[19], N, "touches the edge");
        let mut w = v.clone();
        let report = fill_small_holes(&mut w, 7, N, 3);
        assert_eq!(report.holes_filled, 1);
        assert!(w[29] > 1.0 && w[29] < 3.0 && w[30] > 1.0 && w[30] < 3.0);
    }
}
