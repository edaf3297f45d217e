//! Small pictures of the maps for the report: the DSM as shaded relief, the orthophoto over a
//! light background where it has no data.

use geoff3d_io::cog::{Pixels, Raster};
use geoff3d_io::raster::Canvas;

/// Background of cells without data.
const NODATA: [u8; 3] = [236, 236, 236];

/// Hypsometric colours from low to high (green, yellow, brown, white).
const RAMP: [[f32; 3]; 4] = [
    [40.0, 120.0, 60.0],
    [220.0, 200.0, 90.0],
    [150.0, 90.0, 50.0],
    [250.0, 250.0, 250.0],
];

fn ramp(t: f32) -> [f32; 3] {
    let t = t.clamp(0.0, 1.0) * (RAMP.len() - 1) as f32;
    let i = (t.floor() as usize).min(RAMP.len() - 2);
    let f = t - i as f32;
    std::array::from_fn(|k| RAMP[i][k] * (1.0 - f) + RAMP[i + 1][k] * f)
}

/// The DSM coloured by height between its 2nd and 98th percentiles, shaded by a light from
/// the north-west; returns the picture and that height range.
pub fn dsm_relief(raster: &Raster, cell_m: f64) -> Option<(Canvas, [f32; 2])> {
    let Pixels::Float32 { values, nodata } = &raster.pixels else {
        return None;
    };
    let (w, h) = (raster.width, raster.height);
    let valid = |v: f32| v.is_finite() && v != *nodata;
    let mut sorted: Vec<f32> = values.iter().copied().filter(|&v| valid(v)).collect();
    if sorted.is_empty() {
        return None;
    }
    sorted.sort_by(f32::total_cmp);
    let pick = |q: f64| sorted[((sorted.len() - 1) as f64 * q) as usize];
    let (lo, hi) = (pick(0.02), pick(0.98));
    let span = (hi - lo).max(1e-3);
    let mut canvas = Canvas::new(w as u32, h as u32, NODATA);
    let at = |x: usize, y: usize| values[y * w + x];
    for y in 0..h {
        for x in 0..w {
            let v = at(x, y);
            if !valid(v) {
                continue;
            }
            // Slope from the neighbours (where they have data), lit from the north-west.
            let n = |dx: i64, dy: i64| {
                let (xx, yy) = (x as i64 + dx, y as i64 + dy);
                if xx < 0 || yy < 0 || xx >= w as i64 || yy >= h as i64 {
                    return v;
                }
                let u = at(xx as usize, yy as usize);
                if valid(u) {
                    u
                } else {
                    v
                }
            };
            let gx = (n(1, 0) - n(-1, 0)) as f64 / (2.0 * cell_m);
            let gy = (n(0, 1) - n(0, -1)) as f64 / (2.0 * cell_m);
            let normal = [-gx, gy, 1.0];
            let len = (normal[0].powi(2) + normal[1].powi(2) + 1.0).sqrt();
            let light = [-0.5f64, 0.5, 0.707];
            let shade = ((normal[0] * light[0] + normal[1] * light[1] + normal[2] * light[2]) / len)
                .clamp(0.0, 1.0) as f32;
            let c = ramp((v - lo) / span);
            let k = 0.45 + 0.55 * shade;
            canvas.put(
                x as i64,
                y as i64,
                c.map(|c| (c * k).clamp(0.0, 255.0) as u8),
            );
        }
    }
    Some((canvas, [lo, hi]))
}

/// The orthophoto's colours, the background where alpha is 0.
pub fn ortho_picture(raster: &Raster) -> Option<Canvas> {
    let Pixels::Rgba8 { pixels } = &raster.pixels else {
        return None;
    };
    let mut canvas = Canvas::new(raster.width as u32, raster.height as u32, NODATA);
    for (i, p) in pixels.iter().enumerate() {
        if p[3] > 0 {
            canvas.put(
                (i % raster.width) as i64,
                (i / raster.width) as i64,
                [p[0], p[1], p[2]],
            );
        }
    }
    Some(canvas)
}
