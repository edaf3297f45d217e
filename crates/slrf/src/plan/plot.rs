//! The plan picture a user checks before spending GPU hours: footprints and camera centres
//! coloured by the chunk they are core in, leaf regions, and each chunk's order number.

use super::Plan;
use geoff3d_io::raster::{category_colour, Canvas};
use std::path::Path;

/// Sizes a plan picture may have (longest side, pixels): below, nothing is legible; above,
/// the canvas alone needs gigabytes.
pub const PLOT_SIZE_RANGE: std::ops::RangeInclusive<u32> = 200..=8000;

/// Draw the plan, north up, longest side `size` pixels (clamped to [`PLOT_SIZE_RANGE`]).
pub fn render_plan(plan: &Plan, size: u32) -> Canvas {
    let size = size.clamp(*PLOT_SIZE_RANGE.start(), *PLOT_SIZE_RANGE.end());
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for v in plan.views.iter().filter(|v| v.used) {
        if let Some(f) = v.footprint {
            lo = [lo[0].min(f[0]), lo[1].min(f[1])];
            hi = [hi[0].max(f[2]), hi[1].max(f[3])];
        }
    }
    if !(lo[0].is_finite() && hi[0] > lo[0] - 1.0) {
        lo = [0.0, 0.0];
        hi = [1.0, 1.0];
    }
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-6);
    let margin = 0.04 * span;
    let (lo, hi) = (
        [lo[0] - margin, lo[1] - margin],
        [hi[0] + margin, hi[1] + margin],
    );
    let scale = size as f64 / (hi[0] - lo[0]).max(hi[1] - lo[1]);
    let w = (((hi[0] - lo[0]) * scale).ceil() as u32).clamp(16, size);
    let h = (((hi[1] - lo[1]) * scale).ceil() as u32).clamp(16, size);
    let px = |x: f64, y: f64| ((x - lo[0]) * scale, (hi[1] - y) * scale);
    let mut canvas = Canvas::new(w, h, [250, 250, 250]);

    let mut chunk_of = vec![None; plan.views.len()];
    for c in &plan.chunks {
        for &v in &c.core_views {
            chunk_of[v] = Some(c.id);
        }
    }
    // Footprints, faint, under everything else.
    for (i, v) in plan.views.iter().enumerate() {
        if let (Some(f), Some(c)) = (v.footprint, chunk_of[i]) {
            let (x0, y0) = px(f[0], f[1]);
            let (x1, y1) = px(f[2], f[3]);
            canvas.polygon(
                &[(x0, y0), (x1, y0), (x1, y1), (x0, y1)],
                category_colour(c),
                0.25,
            );
        }
    }
    // Leaf regions (flight frame boxes drawn in the world).
    for c in &plan.chunks {
        if let Some(r) = c.region {
            let corners = [[r[0], r[1]], [r[2], r[1]], [r[2], r[3]], [r[0], r[3]]]
                .map(|q| plan.flight_frame.to_world(q))
                .map(|p| px(p[0], p[1]));
            canvas.polygon(&corners, [60, 60, 60], 0.8);
        }
    }
    // Camera centres.
    let dot = (size as f64 / 400.0).clamp(1.5, 4.0);
    for (i, v) in plan.views.iter().enumerate() {
        if let Some(ctr) = v.center {
            let (x, y) = px(ctr[0], ctr[1]);
            match chunk_of[i] {
                Some(c) => canvas.disc(x, y, dot, category_colour(c)),
                None => canvas.disc(x, y, dot, [0, 0, 0]),
            }
        }
    }
    // Order numbers.
    let glyph = ((size as f64 / 260.0).round() as i64).clamp(1, 8);
    for c in &plan.chunks {
        let (x, y) = px(c.centre[0], c.centre[1]);
        canvas.number(x, y, c.order, glyph, [0, 0, 0]);
    }
    canvas
}

/// Draw and save the plan as PNG.
pub fn save_plan_plot(plan: &Plan, path: &Path, size: u32) -> Result<(), geoff3d_io::IoError> {
    render_plan(plan, size).save_png(path)
}
