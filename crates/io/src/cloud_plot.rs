//! Preview pictures of a fused point cloud: a top view coloured by height and a vertical side
//! profile along a horizontal axis, each with a metric scale bar.
//!
//! Both are a few linear passes over the points into a per-pixel buffer (highest point for the
//! top view, point nearest the section plane for the profile) plus sorts of bounded
//! subsamples for the quantiles, so a 10M-point cloud is cheap. Ties keep the earlier point and
//! the subsamples are fixed strides, so the same cloud always gives the same pixels.

use crate::ply::PointCloud;
use crate::raster::{ramp_colour, Canvas};
use geoff3d_core::stats::quantile_sorted;

/// Quantiles are taken on at most this many points (a deterministic stride subsample of the
/// finite ones): a colour range or a frame needs no more precision, and it bounds the sorts.
const MAX_QUANTILE_SAMPLE: usize = 200_000;
/// Smallest extent (m) a picture spans, so a cloud collapsed to one spot still gets a finite scale.
const MIN_EXTENT_M: f64 = 1.0;
/// Longest side accepted for a picture: beyond this the buffers, not the picture, dominate.
const MAX_SIDE_LIMIT_PX: u32 = 16_384;
/// Share of the inter-quantile distance added on each side of a frame, so the cloud's own
/// fringe beyond the extent quantiles stays in the picture.
const FRAME_MARGIN: f64 = 0.05;

/// How the previews are drawn.
#[derive(Clone, Debug, PartialEq)]
pub struct PlotSettings {
    /// Longest side of the plotted area in pixels, kept within 64..=16384 (the margins and the
    /// scale-bar band are added to it).
    pub max_side_px: u32,
    /// Background colour; the scale bar is drawn light on a dark background and dark on a light one.
    pub background: [u8; 3],
    /// Height quantiles mapped to the two ends of the colour ramp; robust to stray points.
    pub height_quantiles: (f64, f64),
    /// Per-axis quantiles bounding what is shown (plus a 5 % margin, never beyond the data):
    /// fused clouds carry a few points floating far off, which would otherwise shrink the
    /// picture. `(0.0, 1.0)` shows every point.
    pub extent_quantiles: (f64, f64),
    /// Vertical exaggeration of the side profile (1 = same metres per pixel on both axes).
    pub z_exaggeration: f64,
}

impl Default for PlotSettings {
    fn default() -> Self {
        Self {
            max_side_px: 1200,
            background: [20, 20, 24],
            height_quantiles: (0.02, 0.98),
            extent_quantiles: (0.001, 0.999),
            z_exaggeration: 1.0,
        }
    }
}

/// Top view (orthographic, looking down −z): each pixel shows the highest point falling in it,
/// coloured by height between the robust height quantiles; north up, east right, equal scale on
/// both axes, with a scale bar (its length in metres in digits). Points outside the frame set by
/// `extent_quantiles` (in x, y or z) are left out. `None` without finite points.
pub fn render_top_view(cloud: &PointCloud, s: &PlotSettings) -> Option<Canvas> {
    let finite = || cloud.points.iter().filter(|p| is_finite3(p));
    let n = finite().count();
    if n == 0 {
        return None;
    }
    let axes: [Axis; 3] = std::array::from_fn(|k| Axis::new(finite().map(|p| p[k]), n));
    let (z_lo, z_hi) = axes[2].colour_range(s.height_quantiles)?;
    let bounds = axes.each_ref().map(|a| a.frame(s.extent_quantiles));
    let inside = |p: &[f64; 3]| (0..3).all(|k| p[k] >= bounds[k].0 && p[k] <= bounds[k].1);
    let (x0, ex) = padded_span(bounds[0]);
    let (y0, ey) = padded_span(bounds[1]);
    let y_top = y0 + ey;
    let lay = Layout::new([ex, ey], s.max_side_px);

    // Z-buffer: highest z per pixel; −∞ marks an empty pixel.
    let (w, h) = (lay.plot_w as usize, lay.plot_h as usize);
    let mut top = vec![f64::NEG_INFINITY; w * h];
    for p in finite().filter(|p| inside(p)) {
        // `as usize` saturates, so a coordinate a rounding error outside the frame lands on the
        // border pixel instead of wrapping.
        let col = (((p[0] - x0) / lay.mpp) as usize).min(w - 1);
        let row = (((y_top - p[1]) / lay.mpp) as usize).min(h - 1);
        let z = &mut top[row * w + col];
        if p[2] > *z {
            *z = p[2];
        }
    }
    fill_pinholes(&mut top, w, h);

    let mut canvas = lay.canvas(s.background);
    for (i, &z) in top.iter().enumerate() {
        if z > f64::NEG_INFINITY {
            let c = ramp_colour((z - z_lo) / (z_hi - z_lo));
            canvas.put(lay.pad + (i % w) as i64, lay.pad + (i / w) as i64, c);
        }
    }
    lay.scale_bar(&mut canvas, s.background);
    Some(canvas)
}

/// Vertical side profile: the points within `slab_half_width` m of the vertical plane through
/// `centre` (XY) spanned by the horizontal direction `axis` and z. Horizontal = position along
/// `axis` (increasing to the right), vertical = z up, the same metres per pixel on both axes
/// times `z_exaggeration`. Where points share a pixel the one nearest the plane is shown, in its
/// RGB colour if the cloud has colours, else by height. The frame follows `extent_quantiles`
/// as in the top view; the scale bar measures the horizontal axis. `None` if nothing finite
/// lies in the slab or the arguments are unusable.
pub fn render_side_profile(
    cloud: &PointCloud,
    centre: [f64; 2],
    axis: [f64; 2],
    slab_half_width: f64,
    s: &PlotSettings,
) -> Option<Canvas> {
    let norm = axis[0].hypot(axis[1]);
    // Comparisons with NaN are false, so NaN inputs fail these tests as well.
    let usable = norm > 0.0
        && norm.is_finite()
        && centre.iter().all(|c| c.is_finite())
        && slab_half_width >= 0.0;
    if !usable {
        return None;
    }
    let a = [axis[0] / norm, axis[1] / norm];
    let exag = if s.z_exaggeration > 0.0 && s.z_exaggeration.is_finite() {
        s.z_exaggeration
    } else {
        1.0
    };
    // (index, along-axis u, distance to the plane, z) of the finite points inside the slab.
    let slab = || {
        cloud.points.iter().enumerate().filter_map(move |(i, p)| {
            if !is_finite3(p) {
                return None;
            }
            let (dx, dy) = (p[0] - centre[0], p[1] - centre[1]);
            let across = (dx * -a[1] + dy * a[0]).abs();
            (across <= slab_half_width).then_some((i, dx * a[0] + dy * a[1], across, p[2]))
        })
    };
    let n = slab().count();
    if n == 0 {
        return None;
    }
    let u_axis = Axis::new(slab().map(|(_, u, ..)| u), n);
    let z_axis = Axis::new(slab().map(|(.., z)| z), n);
    let (u_lo, u_hi) = u_axis.frame(s.extent_quantiles);
    let (z_lo, z_hi) = z_axis.frame(s.extent_quantiles);
    // Colours only count when there is one per point; otherwise fall back to height.
    let colours = cloud
        .colors
        .as_deref()
        .filter(|c| c.len() == cloud.points.len());
    let (h_lo, h_hi) = match colours {
        Some(_) => (0.0, 1.0),
        None => z_axis.colour_range(s.height_quantiles)?,
    };
    let colour_of = |i: usize| match colours {
        Some(c) => c[i],
        None => ramp_colour((cloud.points[i][2] - h_lo) / (h_hi - h_lo)),
    };
    let (u0, eu) = padded_span((u_lo, u_hi));
    // The vertical axis lives in exaggerated metres so both axes share one pixel size.
    let (v0, ev) = padded_span((z_lo * exag, z_hi * exag));
    let v_top = v0 + ev;
    let lay = Layout::new([eu, ev], s.max_side_px);

    // Depth buffer on the distance to the plane: the section itself wins over what lies behind.
    let (w, h) = (lay.plot_w as usize, lay.plot_h as usize);
    let mut nearest: Vec<(f64, usize)> = vec![(f64::INFINITY, usize::MAX); w * h];
    let inside = |u: f64, z: f64| u >= u_lo && u <= u_hi && z >= z_lo && z <= z_hi;
    for (i, u, across, z) in slab().filter(|&(_, u, _, z)| inside(u, z)) {
        let col = (((u - u0) / lay.mpp) as usize).min(w - 1);
        let row = (((v_top - z * exag) / lay.mpp) as usize).min(h - 1);
        let cell = &mut nearest[row * w + col];
        if across < cell.0 {
            *cell = (across, i);
        }
    }

    let mut canvas = lay.canvas(s.background);
    for (px, &(_, i)) in nearest.iter().enumerate() {
        if i != usize::MAX {
            let (x, y) = (lay.pad + (px % w) as i64, lay.pad + (px / w) as i64);
            canvas.put(x, y, colour_of(i));
        }
    }
    lay.scale_bar(&mut canvas, s.background);
    Some(canvas)
}

/// The main horizontal axis of a cloud and its XY median, for choosing a side profile: the axis
/// is the top eigenvector of the XY covariance of the finite points, normalised, with its sign
/// fixed (x > 0, or y > 0 when x = 0) so it does not depend on point order. The median is taken
/// on the same bounded subsample as the colour quantiles. `None` without finite points.
pub fn main_axis_xy(points: &[[f64; 3]]) -> Option<([f64; 2], [f64; 2])> {
    let finite = || points.iter().filter(|p| is_finite3(p));
    let n = finite().count();
    if n == 0 {
        return None;
    }
    // Two passes (mean, then centred moments) so large coordinates do not cancel.
    let (sx, sy) = finite().fold((0.0, 0.0), |(sx, sy), p| (sx + p[0], sy + p[1]));
    let (mx, my) = (sx / n as f64, sy / n as f64);
    let (mut cxx, mut cyy, mut cxy) = (0.0, 0.0, 0.0);
    for p in finite() {
        let (dx, dy) = (p[0] - mx, p[1] - my);
        cxx += dx * dx;
        cyy += dy * dy;
        cxy += dx * dy;
    }
    // Closed form for a symmetric 2×2 matrix; an isotropic cloud gives atan2(0, 0) = 0, i.e. east.
    let angle = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
    let mut axis = [angle.cos(), angle.sin()];
    if axis[0] < 0.0 || (axis[0] == 0.0 && axis[1] < 0.0) {
        axis = [-axis[0], -axis[1]];
    }
    let median = |k: usize| quantile_sorted(&Axis::new(finite().map(|p| p[k]), n).sample, 0.5);
    Some((axis, [median(0)?, median(1)?]))
}

fn is_finite3(p: &[f64; 3]) -> bool {
    p.iter().all(|c| c.is_finite())
}

/// One coordinate of the drawn points: its full range and a sorted subsample for quantiles.
struct Axis {
    min: f64,
    max: f64,
    /// Every ⌈n / MAX_QUANTILE_SAMPLE⌉-th value, sorted.
    sample: Vec<f64>,
}

impl Axis {
    /// From the `n` (finite) values `values`.
    fn new(values: impl Iterator<Item = f64> + Clone, n: usize) -> Self {
        let (min, max) = values
            .clone()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            });
        let stride = n.div_ceil(MAX_QUANTILE_SAMPLE).max(1);
        let mut sample: Vec<f64> = values.step_by(stride).collect();
        sample.sort_unstable_by(f64::total_cmp);
        Self { min, max, sample }
    }

    /// The quantiles `q` (ordered; a NaN one falls back to `default`).
    fn quantiles(&self, q: (f64, f64), default: (f64, f64)) -> Option<(f64, f64)> {
        let valid = |x: f64, d: f64| if x.is_finite() { x } else { d };
        let (a, b) = (valid(q.0, default.0), valid(q.1, default.1));
        Some((
            quantile_sorted(&self.sample, a.min(b))?,
            quantile_sorted(&self.sample, a.max(b))?,
        ))
    }

    /// The colour range: the quantiles `q`, widened to 1 m around its centre when (nearly)
    /// empty, so a flat cloud gets mid-ramp colours rather than a division by zero.
    fn colour_range(&self, q: (f64, f64)) -> Option<(f64, f64)> {
        let (lo, hi) = self.quantiles(q, (0.02, 0.98))?;
        if hi - lo < 1e-6 {
            let c = 0.5 * (lo + hi);
            return Some((c - 0.5, c + 0.5));
        }
        Some((lo, hi))
    }

    /// The shown part of the axis: the quantiles `q` widened by `FRAME_MARGIN` on each side,
    /// clipped to the data, so a clean cloud is shown whole and far strays are cut off.
    fn frame(&self, q: (f64, f64)) -> (f64, f64) {
        match self.quantiles(q, (0.001, 0.999)) {
            Some((lo, hi)) => {
                let m = FRAME_MARGIN * (hi - lo);
                ((lo - m).max(self.min), (hi + m).min(self.max))
            }
            None => (self.min, self.max),
        }
    }
}

/// Fill the empty pixels that at least 5 of their 8 neighbours surround with the highest of
/// them: a sparse cloud otherwise looks speckled, while real gaps (holes, the outside, edges)
/// stay empty. Reads a copy, so the result does not depend on the scan order.
fn fill_pinholes(top: &mut [f64], w: usize, h: usize) {
    let src = top.to_vec();
    for row in 0..h {
        for col in 0..w {
            if src[row * w + col] > f64::NEG_INFINITY {
                continue;
            }
            let (mut count, mut best) = (0, f64::NEG_INFINITY);
            for r in row.saturating_sub(1)..(row + 2).min(h) {
                for c in col.saturating_sub(1)..(col + 2).min(w) {
                    let z = src[r * w + c];
                    if z > f64::NEG_INFINITY {
                        count += 1;
                        best = best.max(z);
                    }
                }
            }
            if count >= 5 {
                top[row * w + col] = best;
            }
        }
    }
}

/// Start and length of the interval `(lo, hi)`, grown symmetrically to at least `MIN_EXTENT_M`.
fn padded_span((lo, hi): (f64, f64)) -> (f64, f64) {
    let len = (hi - lo).max(MIN_EXTENT_M);
    (0.5 * (lo + hi) - 0.5 * len, len)
}

/// The largest 1·10ᵏ, 2·10ᵏ or 5·10ᵏ metres not above `max_m`, at least 1 m (the digits can
/// only show whole metres).
fn round_length_m(max_m: f64) -> usize {
    let mut best = 1;
    let mut decade = 1usize;
    // Up to 500 km, which still fits a 32-bit usize.
    while decade <= 100_000_000 {
        for m in [1, 2, 5] {
            if (m * decade) as f64 <= max_m {
                best = m * decade;
            }
        }
        decade *= 10;
    }
    best
}

/// Pixel geometry shared by both pictures: the plot area of `plot_w × plot_h` pixels at
/// (`pad`, `pad`), `mpp` metres per pixel, and a band below it holding the scale bar.
#[derive(Clone, Debug)]
struct Layout {
    mpp: f64,
    plot_w: u32,
    plot_h: u32,
    pad: i64,
    /// Pixels per cell of the digit glyphs (and the bar thickness).
    glyph: i64,
    bar_m: usize,
    bar_px: i64,
    width: u32,
    height: u32,
}

impl Layout {
    /// Lay out a plot of `extent` metres (each at least `MIN_EXTENT_M`), longest side `max_side`.
    fn new(extent: [f64; 2], max_side: u32) -> Self {
        let max_side = max_side.clamp(64, MAX_SIDE_LIMIT_PX);
        let mpp = extent[0].max(extent[1]) / max_side as f64;
        // `ceil` of a ratio that should be exactly `max_side` may round up by one; clamp it.
        let side = |e: f64| ((e / mpp).ceil() as u32).clamp(1, max_side);
        let (plot_w, plot_h) = (side(extent[0]), side(extent[1]));
        let glyph = (max_side as i64 / 300).clamp(1, 8);
        let pad = 4 * glyph;
        // About a quarter of the picture's width, but never less than an eighth of `max_side`,
        // so a tall narrow plot still gets a readable bar (the canvas widens to fit it).
        let room = (plot_w as f64).max(max_side as f64 / 2.0) / 4.0;
        let bar_m = round_length_m(room * mpp);
        let bar_px = ((bar_m as f64 / mpp).round() as i64).max(1);
        let text_w = (bar_m.to_string().len() as i64 * 4 + 1) * glyph;
        let width = (plot_w as i64 + 2 * pad).max(pad + bar_px + pad + text_w + pad);
        // Top pad, plot, pad, 7 glyph rows for the bar and its number (white box included).
        let height = plot_h as i64 + 2 * pad + 7 * glyph;
        Self {
            mpp,
            plot_w,
            plot_h,
            pad,
            glyph,
            bar_m,
            bar_px,
            width: width as u32,
            height: height as u32,
        }
    }

    fn canvas(&self, background: [u8; 3]) -> Canvas {
        Canvas::new(self.width, self.height, background)
    }

    /// The bar with end ticks under the plot's left corner, its length in metres beside it.
    fn scale_bar(&self, canvas: &mut Canvas, background: [u8; 3]) {
        let luma = 0.299 * background[0] as f64
            + 0.587 * background[1] as f64
            + 0.114 * background[2] as f64;
        let ink = if luma < 128.0 {
            [235, 235, 235]
        } else {
            [20, 20, 20]
        };
        let g = self.glyph;
        let y = self.pad + self.plot_h as i64 + self.pad / 2 + 7 * g / 2;
        let (x0, x1) = (self.pad, self.pad + self.bar_px);
        canvas.fill_rect(x0, y - g / 2, x1, y + (g - 1) / 2, ink);
        canvas.fill_rect(x0, y - 2 * g, x0 + g - 1, y + 2 * g, ink);
        canvas.fill_rect(x1 - g + 1, y - 2 * g, x1, y + 2 * g, ink);
        let text_w = (self.bar_m.to_string().len() as i64 * 4 - 1) * g;
        let tx = x1 + self.pad + g + text_w / 2;
        canvas.number(tx as f64, y as f64, self.bar_m, g, [0, 0, 0]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Small pictures (0.5 m per pixel for a 100 m scene) so the test grids fill every pixel.
    fn small() -> PlotSettings {
        PlotSettings {
            max_side_px: 200,
            ..PlotSettings::default()
        }
    }

    fn grid(x: (f64, f64), y: (f64, f64), step: f64, z: impl Fn(f64, f64) -> f64) -> Vec<[f64; 3]> {
        let (nx, ny) = (((x.1 - x.0) / step) as usize, ((y.1 - y.0) / step) as usize);
        let mut pts = Vec::new();
        for j in 0..=ny {
            for i in 0..=nx {
                let (px, py) = (x.0 + i as f64 * step, y.0 + j as f64 * step);
                pts.push([px, py, z(px, py)]);
            }
        }
        pts
    }

    /// Colour of the canvas pixel over plot pixel (col, row).
    fn at(c: &Canvas, lay: &Layout, col: u32, row: u32) -> [u8; 3] {
        let (x, y) = (lay.pad as u32 + col, lay.pad as u32 + row);
        c.pixels[(y * c.width + x) as usize]
    }

    /// (x, y) of every canvas pixel with colour `c`.
    fn where_is(canvas: &Canvas, c: [u8; 3]) -> Vec<(u32, u32)> {
        (0..canvas.pixels.len() as u32)
            .filter(|&i| canvas.pixels[i as usize] == c)
            .map(|i| (i % canvas.width, i / canvas.width))
            .collect()
    }

    #[test]
    fn tilted_plane_runs_up_the_ramp_eastwards() {
        // z rises 0 → 10 m from west to east over 100 m × 50 m.
        let pts = grid((0.0, 100.0), (0.0, 50.0), 0.25, |x, _| 0.1 * x);
        let c = render_top_view(&PointCloud::from_points(pts), &small()).unwrap();
        let lay = Layout::new([100.0, 50.0], 200);
        assert_eq!((lay.plot_w, lay.plot_h), (200, 100));
        let row = lay.plot_h / 2;
        // The outer 2 % (x < 2 m, x > 98 m) saturate at the ramp ends.
        assert_eq!(at(&c, &lay, 2, row), ramp_colour(0.0));
        assert_eq!(at(&c, &lay, 197, row), ramp_colour(1.0));
        // In between each pixel shows its highest point (x = col/2 + 0.25 m) on the ramp
        // between the quantiles, 0.2 m and 9.8 m: blue in the west, red in the east.
        for col in (20..=180).step_by(20) {
            let t = (0.1 * (col as f64 * 0.5 + 0.25) - 0.2) / 9.6;
            let (got, want) = (at(&c, &lay, col, row), ramp_colour(t));
            assert!(
                (0..3).all(|k| got[k].abs_diff(want[k]) <= 1),
                "{got:?} vs {want:?}"
            );
        }
        let (west, east) = (at(&c, &lay, 20, row), at(&c, &lay, 180, row));
        assert!(west[2] > west[0] && east[0] > east[2]);
    }

    #[test]
    fn box_on_plane_shows_its_roof_at_the_ramp_end() {
        let mut pts = grid((0.0, 100.0), (0.0, 100.0), 0.5, |_, _| 0.0);
        pts.extend(grid((40.0, 60.0), (40.0, 60.0), 0.25, |_, _| 10.0));
        let c = render_top_view(&PointCloud::from_points(pts), &small()).unwrap();
        let lay = Layout::new([100.0, 100.0], 200);
        assert_eq!(at(&c, &lay, 100, 100), ramp_colour(1.0));
        assert_eq!(at(&c, &lay, 20, 20), ramp_colour(0.0));
        assert_eq!(at(&c, &lay, 20, 180), ramp_colour(0.0));
        // Scale bar: 2 px/m, a quarter of the width is 25 m → a 20 m bar of 40 px, light on dark.
        assert_eq!((lay.bar_m, lay.bar_px), (20, 40));
        let bar_y = lay.pad + lay.plot_h as i64 + lay.pad / 2 + 7 * lay.glyph / 2;
        let bar_mid = c.pixels[(bar_y * c.width as i64 + lay.pad + 20) as usize];
        assert_eq!(bar_mid, [235, 235, 235]);
    }

    #[test]
    fn default_layout_is_full_size() {
        let lay = Layout::new([100.0, 50.0], PlotSettings::default().max_side_px);
        assert_eq!((lay.plot_w, lay.plot_h), (1200, 600));
        assert_eq!((lay.bar_m, lay.bar_px), (20, 240));
        assert!(lay.width >= 1200 && lay.height > 600);
    }

    #[test]
    fn north_is_up_and_east_is_right() {
        let blob =
            |cx: f64, cy: f64, z: f64| grid((cx, cx + 1.0), (cy, cy + 1.0), 0.1, move |_, _| z);
        let mut pts = blob(0.0, 0.0, 0.0);
        pts.extend(blob(0.0, 50.0, 10.0)); // north, high
        pts.extend(blob(50.0, 0.0, 5.0)); // east, middle
        let c = render_top_view(&PointCloud::from_points(pts), &small()).unwrap();
        let mean = |v: Vec<(u32, u32)>| {
            assert!(!v.is_empty());
            let n = v.len() as f64;
            let (sx, sy) = v
                .iter()
                .fold((0.0, 0.0), |(a, b), p| (a + p.0 as f64, b + p.1 as f64));
            (sx / n, sy / n)
        };
        let origin = mean(where_is(&c, ramp_colour(0.0)));
        let north = mean(where_is(&c, ramp_colour(1.0)));
        let east = mean(where_is(&c, ramp_colour(0.5)));
        // 50 m at 51 m per 200 px is about 196 px.
        assert!(north.1 + 150.0 < origin.1, "{north:?} {origin:?}");
        assert!((north.0 - origin.0).abs() < 5.0);
        assert!(east.0 > origin.0 + 150.0, "{east:?} {origin:?}");
        assert!((east.1 - origin.1).abs() < 5.0);
    }

    /// Ground 100 m long along x, a 20 m tower in the slab at x = 0 and another one outside it.
    fn street() -> PointCloud {
        let mut pts = grid((-50.0, 50.0), (-5.0, 5.0), 0.25, |_, _| 0.0);
        let ground = pts.len();
        for tower_y in [0.0, 20.0] {
            for k in 0..=80 {
                let z = k as f64 * 0.25;
                pts.extend(grid(
                    (-5.0, 5.0),
                    (tower_y - 2.0, tower_y + 2.0),
                    0.5,
                    |_, _| z,
                ));
            }
        }
        let mut colors = vec![[0, 200, 0]; ground];
        colors.resize(pts.len(), [200, 0, 0]);
        PointCloud {
            points: pts,
            colors: Some(colors),
            ..Default::default()
        }
    }

    #[test]
    fn side_profile_puts_the_tower_above_the_ground_line() {
        let cloud = street();
        let s = small();
        let c = render_side_profile(&cloud, [0.0, 0.0], [1.0, 0.0], 3.0, &s).unwrap();
        let green = where_is(&c, [0, 200, 0]);
        let red = where_is(&c, [200, 0, 0]);
        // The ground is one line across the picture; the tower stands on it, 20 m = 40 px tall.
        let ground_row = green[0].1;
        assert!(green.iter().all(|p| p.1 == ground_row));
        assert_eq!(green.len(), 200);
        let top = red.iter().map(|p| p.1).min().unwrap();
        assert!(
            (38..=40).contains(&(ground_row - top)),
            "{ground_row} {top}"
        );
        assert!(red.iter().all(|p| p.1 < ground_row));
        // Only the tower inside the slab: red columns stay within ±5 m (10 px) of the centre.
        let centre_col = (c.width / 2) as i64;
        assert!(red.iter().all(|p| (p.0 as i64 - centre_col).abs() <= 11));
        // A reversed (and unnormalised) axis mirrors the picture, nothing else.
        let flipped = render_side_profile(&cloud, [0.0, 0.0], [-2.0, 0.0], 3.0, &s).unwrap();
        assert_eq!(where_is(&flipped, [200, 0, 0]).len(), red.len());
    }

    #[test]
    fn side_profile_without_colours_uses_height() {
        let mut cloud = street();
        cloud.colors = None;
        let s = PlotSettings {
            z_exaggeration: 2.0,
            ..small()
        };
        let c = render_side_profile(&cloud, [0.0, 0.0], [1.0, 0.0], 3.0, &s).unwrap();
        let low = where_is(&c, ramp_colour(0.0));
        let high = where_is(&c, ramp_colour(1.0));
        assert!(!high.is_empty());
        // Twice exaggerated, the 20 m tower spans 80 px instead of 40.
        let ground_row = low.iter().map(|p| p.1).max().unwrap();
        assert!(high.iter().all(|p| p.1 + 70 < ground_row));
    }

    #[test]
    fn nothing_to_draw_gives_none() {
        let s = small();
        let empty = PointCloud::default();
        let bad = PointCloud::from_points(vec![
            [f64::NAN, 0.0, 0.0],
            [0.0, f64::INFINITY, 1.0],
            [1.0, 2.0, f64::NEG_INFINITY],
        ]);
        for cloud in [&empty, &bad] {
            assert!(render_top_view(cloud, &s).is_none());
            assert!(render_side_profile(cloud, [0.0, 0.0], [1.0, 0.0], 5.0, &s).is_none());
            assert!(main_axis_xy(&cloud.points).is_none());
        }
        let c = street();
        assert!(render_side_profile(&c, [0.0, 0.0], [0.0, 0.0], 3.0, &s).is_none());
        assert!(render_side_profile(&c, [0.0, 0.0], [f64::NAN, 1.0], 3.0, &s).is_none());
        assert!(render_side_profile(&c, [0.0, 0.0], [1.0, 0.0], f64::NAN, &s).is_none());
        // A slab away from everything holds no points.
        assert!(render_side_profile(&c, [0.0, 500.0], [1.0, 0.0], 3.0, &s).is_none());
    }

    #[test]
    fn invalid_points_are_skipped_and_output_is_deterministic() {
        let clean = street();
        let mut dirty = clean.clone();
        let mut colors = dirty.colors.take().unwrap();
        let junk = [
            [f64::NAN, 0.0, 0.0],
            [1e3, f64::INFINITY, 0.0],
            [0.0, 0.0, f64::NAN],
        ];
        for (k, p) in junk.into_iter().enumerate() {
            dirty.points.insert(k * 1000, p);
            colors.insert(k * 1000, [1, 2, 3]);
        }
        dirty.colors = Some(colors);
        let s = small();
        let top = |c: &PointCloud| render_top_view(c, &s).unwrap().pixels;
        let side = |c: &PointCloud| {
            render_side_profile(c, [0.0, 0.0], [1.0, 0.0], 3.0, &s)
                .unwrap()
                .pixels
        };
        assert_eq!(top(&clean), top(&clean));
        assert_eq!(top(&clean), top(&dirty));
        assert_eq!(side(&clean), side(&clean));
        assert_eq!(side(&clean), side(&dirty));
    }

    #[test]
    fn a_cloud_at_one_spot_still_draws() {
        let cloud = PointCloud::from_points(vec![[5.0, 5.0, 2.0]; 10]);
        let s = PlotSettings {
            background: [255, 255, 255],
            ..small()
        };
        let c = render_top_view(&cloud, &s).unwrap();
        assert!(c.width >= 200 && c.height >= 200);
        // One pixel, mid-ramp (the height range is widened around the single height).
        assert_eq!(where_is(&c, ramp_colour(0.5)).len(), 1);
        assert!(
            c.pixels.contains(&[20, 20, 20]),
            "a dark scale bar on white"
        );
        let p = render_side_profile(&cloud, [5.0, 5.0], [0.0, 1.0], 0.0, &s).unwrap();
        assert_eq!(where_is(&p, ramp_colour(0.5)).len(), 1);
    }

    #[test]
    fn main_axis_follows_the_long_direction() {
        // A 200 m × 20 m strip around (10, −5) whose direction is given as (−0.6, −0.8): the
        // answer must still come back with x > 0.
        let (d, n) = ([-0.6, -0.8], [-0.8, 0.6]);
        let mut pts = Vec::new();
        for i in -100..=100 {
            for j in -10..=10 {
                let (u, v) = (i as f64, j as f64);
                pts.push([10.0 + u * d[0] + v * n[0], -5.0 + u * d[1] + v * n[1], 0.0]);
            }
        }
        pts.push([f64::NAN, 0.0, 0.0]);
        let (axis, median) = main_axis_xy(&pts).unwrap();
        assert!(
            (axis[0] - 0.6).abs() < 1e-9 && (axis[1] - 0.8).abs() < 1e-9,
            "{axis:?}"
        );
        assert!((median[0] - 10.0).abs() < 1e-9 && (median[1] + 5.0).abs() < 1e-9);
        // Straight north–south: the axis points north.
        let ns: Vec<[f64; 3]> = (0..10).map(|i| [0.0, -(i as f64), 0.0]).collect();
        let axis = main_axis_xy(&ns).unwrap().0;
        assert!(
            axis[0].abs() < 1e-12 && (axis[1] - 1.0).abs() < 1e-12,
            "{axis:?}"
        );
    }

    #[test]
    fn quantiles_use_a_bounded_subsample() {
        let n = 1_000_000;
        let ax = Axis::new((0..n).map(|i| i as f64), n);
        assert_eq!(ax.sample.len(), MAX_QUANTILE_SAMPLE);
        assert_eq!((ax.min, ax.max), (0.0, 999_999.0));
        let (lo, hi) = ax.colour_range((0.02, 0.98)).unwrap();
        assert!(
            (lo - 20_000.0).abs() < 10.0 && (hi - 980_000.0).abs() < 10.0,
            "{lo} {hi}"
        );
        // A clean, even spread is framed whole; (0, 1) is the full range.
        assert_eq!(ax.frame((0.001, 0.999)), (0.0, 999_999.0));
        assert_eq!(ax.frame((0.0, 1.0)), (0.0, 999_999.0));
        // Swapped or invalid quantiles still give an ordered range.
        let small = Axis::new((0..100).map(f64::from), 100);
        let (a, b) = small.colour_range((0.9, f64::NAN)).unwrap();
        assert!(a < b);
    }

    #[test]
    fn far_strays_do_not_shrink_the_picture() {
        let mut pts = grid((0.0, 100.0), (0.0, 100.0), 0.5, |_, _| 0.0);
        pts.extend(grid((40.0, 60.0), (40.0, 60.0), 0.25, |_, _| 10.0));
        let roof = |c: &Canvas| where_is(c, ramp_colour(1.0));
        let clean = render_top_view(&PointCloud::from_points(pts.clone()), &small()).unwrap();
        // Two strays kilometres off (mid-ramp height) and one floating 900 m above the ground.
        pts.extend([[5e3, 5e3, 5.0], [-3e3, 50.0, 5.0], [20.0, 20.0, 900.0]]);
        let stray = render_top_view(&PointCloud::from_points(pts), &small()).unwrap();
        assert_eq!(stray.width, clean.width);
        assert!(stray.height as f64 > 0.9 * clean.height as f64);
        // Without the frame the roof would shrink to a few pixels; the margin costs only ~10 %.
        let (a, b) = (roof(&clean).len() as f64, roof(&stray).len() as f64);
        assert!(b > 0.75 * a && b <= a, "{a} {b}");
        // None of the strays is drawn: nothing mid-ramp, nothing high outside the roof.
        assert!(where_is(&stray, ramp_colour(0.5)).is_empty());
        let (x_min, y_min) = roof(&stray)
            .iter()
            .fold((u32::MAX, u32::MAX), |(x, y), p| (x.min(p.0), y.min(p.1)));
        assert!(x_min > 60 && y_min > 60, "{x_min} {y_min}");
    }

    #[test]
    fn pinholes_are_filled_but_gaps_stay() {
        let e = f64::NEG_INFINITY;
        // A lone hole inside a patch is filled with its highest neighbour; the open outside is not.
        #[rustfmt::skip]
        let mut top = vec![
            1.0, 2.0, 1.0, e,
            1.0, e,   3.0, e,
            1.0, 1.0, 1.0, e,
        ];
        fill_pinholes(&mut top, 4, 3);
        assert_eq!(top[5], 3.0);
        assert!(top[3] == e && top[7] == e && top[11] == e);
    }

    #[test]
    fn scale_bar_lengths_are_round() {
        assert_eq!(round_length_m(0.3), 1);
        assert_eq!(round_length_m(37.0), 20);
        assert_eq!(round_length_m(100.0), 100);
        assert_eq!(round_length_m(499.0), 200);
        assert_eq!(round_length_m(540.0), 500);
        assert_eq!(round_length_m(f64::NAN), 1);
    }
}
