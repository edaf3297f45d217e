//! The true orthophoto: every cell's colour is sampled from the images that see its DSM point,
//! preferring the most nadir view in which the point is not hidden by the DSM, and blending
//! with the other unhidden views that are nearly as nadir, so the colour changes gradually
//! where the preferred view changes (seam-aware blending) instead of cutting along a line.
//!
//! Per cell: the DSM point in the run's ENU frame; the views whose image it falls in, most
//! nadir first; for each, a march along the ray to the camera over the DSM (hidden where the
//! DSM stands above the ray by more than one DSM cell). The first unhidden view sets the best
//! nadir cosine c; every unhidden view within `BLEND_COSINE` of c is blended with a weight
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
/// The blend weight falls to zero over this fraction of the image's shorter side at its border.
const BORDER_FEATHER: f64 = 0.1;
/// Bucket edge (in ortho cells) of the index of view footprints.
const BUCKET: usize = 64;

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
    fn height_at_cell(&self, x: i64, y: i64) -> Option<f64> {
        let g = self.grid;
        if x < 0 || y < 0 || x as usize >= g.width || y as usize >= g.height {
            return None;
        }
        let v = self.values[y as usize * g.width + x as usize];
        (v != self.nodata && v.is_finite()).then_some(v as f64)
    }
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
    let top = dsm
        .values
        .iter()
        .filter(|v| **v != dsm.nodata && v.is_finite())
        .fold(f64::NEG_INFINITY, |m, &v| m.max(v as f64));
    let buckets = footprint_buckets(grid, frame, dsm, &prepared);
    let across = grid.width.div_ceil(BUCKET);
    let rows: Vec<(Vec<[u8; 4]>, OrthoCounts)> = (0..grid.height)
        .into_par_iter()
        .map(|y| {
            let mut counts = OrthoCounts::default();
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
                    colour_cell(
                        &cell,
                        frame,
                        dsm,
                        dsm_per_cell,
                        top,
                        &prepared,
                        candidates,
                        &mut counts,
                    )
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
    dsm: &DsmSurface,
    views: &[Prepared],
) -> Vec<Vec<usize>> {
    let valid = dsm
        .values
        .iter()
        .filter(|v| **v != dsm.nodata && v.is_finite());
    let (lo, hi) = valid.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
        (lo.min(v as f64), hi.max(v as f64))
    });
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

#[allow(clippy::too_many_arguments)]
fn colour_cell(
    cell: &Cell,
    frame: &LocalFrame,
    dsm: &DsmSurface,
    dsm_per_cell: f64,
    top: f64,
    views: &[Prepared],
    candidates: &[usize],
    counts: &mut OrthoCounts,
) -> [u8; 4] {
    let p = frame.at(cell.x, cell.y, cell.h);
    // In-image views with their nadir cosine and image position, most nadir first.
    let mut seen: Vec<(f64, usize, f64, f64)> = candidates
        .iter()
        .filter_map(|&i| {
            let v = &views[i];
            let q = v.w2c.apply(&p);
            let (u, vv) = v.view.k.project(&q)?;
            let inside =
                u >= 0.0 && vv >= 0.0 && u < v.view.k.width as f64 && vv < v.view.k.height as f64;
            let to_cam = v.centre - p;
            inside.then(|| (to_cam.z / to_cam.norm(), i, u, vv))
        })
        .collect();
    if seen.is_empty() {
        return [0; 4];
    }
    seen.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let to_cells = frame.cells_per_metre(cell.x, cell.y, cell.h);
    let mut best: Option<f64> = None;
    let (mut sum, mut weights, mut used) = ([0f64; 3], 0f64, 0usize);
    for &(cosine, i, u, v) in &seen {
        if best.is_some_and(|b| cosine < b - BLEND_COSINE) {
            break;
        }
        if hidden(
            &p,
            cell,
            &views[i].centre,
            dsm,
            dsm_per_cell,
            top,
            &to_cells,
        ) {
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

/// Whether the DSM stands above the segment from `p` to the camera `c` by more than one DSM
/// cell, marching in steps of half a DSM cell and skipping the point's own neighbourhood.
fn hidden(
    p: &Vec3,
    cell: &Cell,
    c: &Vec3,
    dsm: &DsmSurface,
    dsm_per_cell: f64,
    top: f64,
    to_cells: &[[f64; 2]; 2],
) -> bool {
    let d = c - p;
    let horizontal = (d.x * d.x + d.y * d.y).sqrt();
    let dsm_cell = dsm.grid.cell;
    if horizontal < dsm_cell {
        return false;
    }
    let tolerance = dsm_cell;
    let rise_per_metre = d.z / horizontal;
    let step = 0.5 * dsm_cell;
    let mut s = 2.0 * dsm_cell;
    while s < horizontal {
        let ray_h = cell.h + rise_per_metre * s;
        if ray_h > top + tolerance {
            return false;
        }
        let (dx, dy) = (d.x / horizontal * s, d.y / horizontal * s);
        // ENU offset → ortho cells → DSM cells.
        let ox = cell.x + to_cells[0][0] * dx + to_cells[0][1] * dy;
        let oy = cell.y + to_cells[1][0] * dx + to_cells[1][1] * dy;
        let (qx, qy) = (
            (ox * dsm_per_cell).floor() as i64,
            (oy * dsm_per_cell).floor() as i64,
        );
        if dsm
            .height_at_cell(qx, qy)
            .is_some_and(|z| z > ray_h + tolerance)
        {
            return true;
        }
        s += step;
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
