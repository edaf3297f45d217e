//! The true orthophoto: every cell's colour is sampled from the images that see its DSM point,
//! preferring the most nadir view in which the point is not hidden by the DSM, and blending
//! with the other unhidden views that are nearly as nadir, so the colour changes gradually
//! where the preferred view changes (seam-aware blending) instead of cutting along a line.
//!
//! Per cell: the DSM point in the run's ENU frame; the views whose image it falls in, most
//! nadir first; for each, a march along the ray to the camera over the DSM (hidden where the
//! DSM stands above the ray by more than one DSM cell). The first unhidden view sets the best
//! nadir cosine c; the unhidden views within `BLEND_COSINE` of c (at most `MAX_BLENDED`) are
//! blended with a weight
//! that falls linearly to zero at c − BLEND_COSINE and towards its image border. Where every
//! view that sees the point has it hidden, the most nadir one is used (counted in the
//! report); a cell with no DSM height, or in no image, is transparent.

use super::grid::MapGrid;
use super::local_frame::LocalFrame;
use geoff3d_core::predictor::RgbImage;
use geoff3d_core::{Pinhole, Se3, Vec3};
use rayon::prelude::*;

/// Views whose nadir cosine is within this of the best unhidden view's are blended.
pub const BLEND_COSINE: f64 = 0.05;
/// At most this many views are blended into a cell (the most nadir unhidden ones).
pub const MAX_BLENDED: usize = 3;
/// The blend weight falls to zero over this fraction of the image's shorter side at its border.
const BORDER_FEATHER: f64 = 0.1;
/// Bucket edge (in ortho cells) of the index of view footprints.
const BUCKET: usize = 32;

/// One view: pose (local ENU, camera to world), intrinsics and its image at those intrinsics'
/// size.
pub struct OrthoView<'a> {
    pub c2w: Se3,
    pub k: Pinhole,
    pub image: &'a RgbImage,
}

/// The DSM the orthophoto stands on.
pub struct DsmSurface<'a> {
    pub grid: &'a MapGrid,
    pub values: &'a [f32],
    pub nodata: f32,
}

/// What the orthophoto holds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct OrthoCounts {
    pub cells_coloured: usize,
    /// Cells coloured from more than one view.
    pub cells_blended: usize,
    /// Cells whose every view had the point hidden (coloured from the most nadir one).
    pub cells_all_hidden: usize,
}

impl DsmSurface<'_> {
    /// Lowest and highest valid height.
    fn height_range(&self) -> (f64, f64) {
        let valid = self
            .values
            .iter()
            .filter(|v| **v != self.nodata && v.is_finite());
        valid.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v as f64), hi.max(v as f64))
        })
    }

    fn height_at_cell(&self, x: i64, y: i64) -> Option<f64> {
        let g = self.grid;
        if x < 0 || y < 0 || x as usize >= g.width || y as usize >= g.height {
            return None;
        }
        let v = self.values[y as usize * g.width + x as usize];
        (v != self.nodata && v.is_finite()).then_some(v as f64)
    }
}

/// What every cell's colouring reads.
struct Context<'a> {
    frame: &'a LocalFrame,
    dsm: &'a DsmSurface<'a>,
    blocks: BlockMaxima,
    /// DSM cells per orthophoto cell (≤ 1).
    dsm_per_cell: f64,
    /// The DSM's highest height.
    top: f64,
    views: Vec<Prepared<'a>>,
}

struct Prepared<'a> {
    view: &'a OrthoView<'a>,
    w2c: Se3,
    centre: Vec3,
}

/// Colour every cell of `grid` (which must share the DSM's west/north edges; its cells may be
/// finer).
pub fn true_orthophoto(
    grid: &MapGrid,
    frame: &LocalFrame,
    dsm: &DsmSurface,
    views: &[OrthoView],
) -> (Vec<[u8; 4]>, OrthoCounts) {
    let prepared: Vec<Prepared> = views
        .iter()
        .map(|v| Prepared {
            view: v,
            w2c: v.c2w.inverse(),
            centre: v.c2w.t,
        })
        .collect();
    let dsm_per_cell = grid.cell / dsm.grid.cell;
    let (lowest, top) = dsm.height_range();
    let buckets = footprint_buckets(grid, frame, (lowest, top), &prepared);
    let ctx = Context {
        frame,
        dsm,
        blocks: BlockMaxima::new(dsm),
        dsm_per_cell,
        top,
        views: prepared,
    };
    let across = grid.width.div_ceil(BUCKET);
    let rows: Vec<(Vec<[u8; 4]>, OrthoCounts)> = (0..grid.height)
        .into_par_iter()
        .map(|y| {
            let mut counts = OrthoCounts::default();
            // One buffer of in-image views per row, not one allocation per cell.
            let mut seen = Vec::new();
            let row = (0..grid.width)
                .map(|x| {
                    let h = dsm.height_at_cell(
                        ((x as f64 + 0.5) * dsm_per_cell) as i64,
                        ((y as f64 + 0.5) * dsm_per_cell) as i64,
                    );
                    let Some(h) = h else {
                        return [0; 4];
                    };
                    let candidates = &buckets[(y / BUCKET) * across + x / BUCKET];
                    let cell = Cell {
                        x: x as f64 + 0.5,
                        y: y as f64 + 0.5,
                        h,
                    };
                    colour_cell(&ctx, &cell, candidates, &mut seen, &mut counts)
                })
                .collect();
            (row, counts)
        })
        .collect();
    let mut counts = OrthoCounts::default();
    let mut pixels = Vec::with_capacity(grid.width * grid.height);
    for (row, c) in rows {
        pixels.extend(row);
        counts.cells_coloured += c.cells_coloured;
        counts.cells_blended += c.cells_blended;
        counts.cells_all_hidden += c.cells_all_hidden;
    }
    (pixels, counts)
}

/// An ortho cell: fractional ortho-grid coordinates of its centre and its DSM height.
struct Cell {
    x: f64,
    y: f64,
    h: f64,
}

/// Per bucket of ortho cells, the views whose image can contain one of its DSM points
/// (corners of the bucket at the lowest and highest DSM heights, projected).
fn footprint_buckets(
    grid: &MapGrid,
    frame: &LocalFrame,
    (lo, hi): (f64, f64),
    views: &[Prepared],
) -> Vec<Vec<usize>> {
    let (across, down) = (grid.width.div_ceil(BUCKET), grid.height.div_ceil(BUCKET));
    (0..across * down)
        .into_par_iter()
        .map(|b| {
            let (bx, by) = ((b % across * BUCKET) as f64, (b / across * BUCKET) as f64);
            let (ex, ey) = (
                ((b % across + 1) * BUCKET).min(grid.width) as f64,
                ((b / across + 1) * BUCKET).min(grid.height) as f64,
            );
            let corners: Vec<Vec3> = [(bx, by), (ex, by), (bx, ey), (ex, ey)]
                .iter()
                .flat_map(|&(x, y)| [frame.at(x, y, lo), frame.at(x, y, hi)])
                .collect();
            (0..views.len())
                .filter(|&i| may_see(&views[i], &corners))
                .collect()
        })
        .collect()
}

/// Whether the view's image may contain part of the box spanned by `corners`: some corner
/// projects inside, or the corners' projections straddle the image (a box larger than the
/// footprint). Conservative: false positives only cost time.
fn may_see(v: &Prepared, corners: &[Vec3]) -> bool {
    let (w, h) = (v.view.k.width as f64, v.view.k.height as f64);
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for c in corners {
        let p = v.w2c.apply(c);
        if p.z <= 0.0 {
            // A corner behind the camera: the box is large or beside it; keep the view.
            return true;
        }
        let (u, vv) = (
            v.view.k.fx * p.x / p.z + v.view.k.cx,
            v.view.k.fy * p.y / p.z + v.view.k.cy,
        );
        lo = [lo[0].min(u), lo[1].min(vv)];
        hi = [hi[0].max(u), hi[1].max(vv)];
    }
    hi[0] >= 0.0 && hi[1] >= 0.0 && lo[0] < w && lo[1] < h
}

fn colour_cell(
    ctx: &Context,
    cell: &Cell,
    candidates: &[usize],
    seen: &mut Vec<(f64, usize, f64, f64)>,
    counts: &mut OrthoCounts,
) -> [u8; 4] {
    let (frame, views) = (ctx.frame, &ctx.views);
    let p = frame.at(cell.x, cell.y, cell.h);
    // In-image views with their nadir cosine and image position, most nadir first.
    seen.clear();
    seen.extend(candidates.iter().filter_map(|&i| {
        let v = &views[i];
        let q = v.w2c.apply(&p);
        let (u, vv) = v.view.k.project(&q)?;
        let inside =
            u >= 0.0 && vv >= 0.0 && u < v.view.k.width as f64 && vv < v.view.k.height as f64;
        let to_cam = v.centre - p;
        inside.then(|| (to_cam.z / to_cam.norm(), i, u, vv))
    }));
    if seen.is_empty() {
        return [0; 4];
    }
    seen.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let to_cells = frame.cells_per_metre(cell.x, cell.y, cell.h);
    let mut best: Option<f64> = None;
    let (mut sum, mut weights, mut used) = ([0f64; 3], 0f64, 0usize);
    for &(cosine, i, u, v) in seen.iter() {
        if best.is_some_and(|b| cosine < b - BLEND_COSINE) {
            break;
        }
        if hidden(ctx, &p, cell, &views[i].centre, &to_cells) {
            continue;
        }
        let b = *best.get_or_insert(cosine);
        let k = &views[i].view.k;
        let border = (u.min(k.width as f64 - u).min(v).min(k.height as f64 - v)
            / (BORDER_FEATHER * k.width.min(k.height) as f64))
            .clamp(1e-3, 1.0);
        let w = border * ((cosine - (b - BLEND_COSINE)) / BLEND_COSINE).clamp(1e-3, 1.0);
        let c = bilinear(views[i].view.image, u, v);
        for ch in 0..3 {
            sum[ch] += w * c[ch];
        }
        weights += w;
        used += 1;
    }
    counts.cells_coloured += 1;
    if used == 0 {
        counts.cells_all_hidden += 1;
        let (_, i, u, v) = seen[0];
        let c = bilinear(views[i].view.image, u, v);
        return [
            c[0].round() as u8,
            c[1].round() as u8,
            c[2].round() as u8,
            255,
        ];
    }
    if used > 1 {
        counts.cells_blended += 1;
    }
    let px = |ch: usize| (sum[ch] / weights).round().clamp(0.0, 255.0) as u8;
    [px(0), px(1), px(2), 255]
}

/// DSM cells per side of a block of [`BlockMaxima`].
const BLOCK: usize = 16;

/// The highest DSM height of every block of BLOCK × BLOCK DSM cells, so a ray that passes
/// above a block's highest cell skips the block instead of visiting its cells.
pub struct BlockMaxima {
    across: usize,
    down: usize,
    max: Vec<f64>,
}

impl BlockMaxima {
    pub fn new(dsm: &DsmSurface) -> Self {
        let g = dsm.grid;
        let (across, down) = (g.width.div_ceil(BLOCK), g.height.div_ceil(BLOCK));
        let mut max = vec![f64::NEG_INFINITY; across * down];
        for y in 0..g.height {
            for x in 0..g.width {
                let v = dsm.values[y * g.width + x];
                if v != dsm.nodata && v.is_finite() {
                    let b = &mut max[(y / BLOCK) * across + x / BLOCK];
                    *b = b.max(v as f64);
                }
            }
        }
        BlockMaxima { across, down, max }
    }

    fn at(&self, bx: i64, by: i64) -> f64 {
        if bx < 0 || by < 0 || bx as usize >= self.across || by as usize >= self.down {
            return f64::NEG_INFINITY;
        }
        self.max[by as usize * self.across + bx as usize]
    }
}

/// Whether the DSM stands above the segment from `p` to the camera `c` by more than one DSM
/// cell: a march one DSM cell at a time from two cells away (the point's own neighbourhood
/// is its surface), skipping the blocks whose highest cell is below the ray, until the ray is
/// above the whole DSM or at the camera.
fn hidden(ctx: &Context, p: &Vec3, cell: &Cell, c: &Vec3, to_cells: &[[f64; 2]; 2]) -> bool {
    let (dsm, blocks, dsm_per_cell, top) = (ctx.dsm, &ctx.blocks, ctx.dsm_per_cell, ctx.top);
    let d = c - p;
    let horizontal = (d.x * d.x + d.y * d.y).sqrt();
    let dsm_cell = dsm.grid.cell;
    if horizontal < dsm_cell {
        return false;
    }
    let tolerance = dsm_cell;
    let rise = d.z / horizontal;
    // DSM cell coordinates of the point, and their change per horizontal metre towards c.
    let q0 = [cell.x * dsm_per_cell, cell.y * dsm_per_cell];
    let (ux, uy) = (d.x / horizontal, d.y / horizontal);
    let v = [
        dsm_per_cell * (to_cells[0][0] * ux + to_cells[0][1] * uy),
        dsm_per_cell * (to_cells[1][0] * ux + to_cells[1][1] * uy),
    ];
    let mut s = 2.0 * dsm_cell;
    while s < horizontal {
        let ray_h = cell.h + rise * s;
        if ray_h > top + tolerance {
            return false;
        }
        let q = [q0[0] + v[0] * s, q0[1] + v[1] * s];
        let (bx, by) = ((q[0] / BLOCK as f64).floor(), (q[1] / BLOCK as f64).floor());
        if rise >= 0.0 && ray_h > blocks.at(bx as i64, by as i64) + tolerance {
            // Rising, the ray stays above this block to its exit: jump there.
            let exit = |axis: usize, b: f64| {
                if v[axis] > 0.0 {
                    ((b + 1.0) * BLOCK as f64 - q[axis]) / v[axis]
                } else if v[axis] < 0.0 {
                    (b * BLOCK as f64 - q[axis]) / v[axis]
                } else {
                    f64::INFINITY
                }
            };
            s += exit(0, bx).min(exit(1, by)).max(0.0) + 1e-6 * dsm_cell;
            continue;
        }
        if dsm
            .height_at_cell(q[0].floor() as i64, q[1].floor() as i64)
            .is_some_and(|z| z > ray_h + tolerance)
        {
            return true;
        }
        s += dsm_cell;
    }
    false
}

/// Bilinear sample at continuous pixel coordinates (pixel centres at +0.5), edges clamped.
fn bilinear(img: &RgbImage, u: f64, v: f64) -> [f64; 3] {
    let (w, h) = (img.width as i64, img.height as i64);
    let (fx, fy) = (u - 0.5, v - 0.5);
    let (x0, y0) = (fx.floor() as i64, fy.floor() as i64);
    let (tx, ty) = (fx - x0 as f64, fy - y0 as f64);
    let at = |x: i64, y: i64, ch: usize| {
        let (x, y) = (x.clamp(0, w - 1) as usize, y.clamp(0, h - 1) as usize);
        img.data[(y * img.width as usize + x) * 3 + ch] as f64
    };
    let mut out = [0.0; 3];
    for (ch, o) in out.iter_mut().enumerate() {
        *o = (at(x0, y0, ch) * (1.0 - tx) + at(x0 + 1, y0, ch) * tx) * (1.0 - ty)
            + (at(x0, y0 + 1, ch) * (1.0 - tx) + at(x0 + 1, y0 + 1, ch) * tx) * ty;
    }
    out
}
