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
//!
//! The cells are coloured in bands of rows, each from the images of the views that can see
//! it, loaded for the band and dropped after it, so a survey of any size needs only one band's
//! images in memory ([`true_orthophoto`]'s budget). A cell's colour depends only on the views
//! that can see it, so the bands give the pixels one pass over every row gives.

use super::footprint_index::{view_ground_box, ViewIndex, XyBox};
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

/// One view's camera: pose (local ENU, camera to world) and intrinsics; its image, loaded
/// when a band needs it, is at those intrinsics' size.
#[derive(Clone, Copy, Debug)]
pub struct OrthoCamera {
    pub c2w: Se3,
    pub k: Pinhole,
}

impl OrthoCamera {
    /// Bytes of its RGB image.
    pub fn image_bytes(&self) -> u64 {
        3 * self.k.width as u64 * self.k.height as u64
    }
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

impl OrthoCounts {
    fn add(&mut self, other: &OrthoCounts) {
        self.cells_coloured += other.cells_coloured;
        self.cells_blended += other.cells_blended;
        self.cells_all_hidden += other.cells_all_hidden;
    }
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
    views: Vec<Prepared>,
}

struct Prepared {
    k: Pinhole,
    w2c: Se3,
    centre: Vec3,
}

impl From<&OrthoCamera> for Prepared {
    fn from(c: &OrthoCamera) -> Self {
        Prepared {
            k: c.k,
            w2c: c.c2w.inverse(),
            centre: c.c2w.t,
        }
    }
}

/// The orthophoto's pixels and what made them.
pub struct Orthophoto {
    pub pixels: Vec<[u8; 4]>,
    pub counts: OrthoCounts,
    /// Bands of rows coloured one after the other (1: every image at once).
    pub bands: usize,
    /// Views whose image coloured (or could have coloured) some cell.
    pub views_used: usize,
    /// Views some band needed whose image could not be read, with the reason, by index.
    pub unread: Vec<(usize, String)>,
}

/// Some consecutive rows of the orthophoto, coloured: what one task makes
/// ([`colour_rows`]); [`assemble`] puts the parts of every row together.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OrthoPart {
    /// The cell rows, top first.
    pub rows: std::ops::Range<usize>,
    /// Row by row; not serialised (a task stores them as raw RGBA beside its record).
    #[serde(skip)]
    pub pixels: Vec<[u8; 4]>,
    pub counts: OrthoCounts,
    /// Bands of rows whose images were loaded one after the other.
    pub bands: usize,
    /// Views whose image was read, ascending.
    pub used: Vec<usize>,
    /// Views whose image could not be read, with the reason, ascending.
    pub unread: Vec<(usize, String)>,
}

/// A camera's image for a band, or why it cannot be read.
pub type ImageLoader<'a> = dyn Fn(usize) -> Result<RgbImage, String> + Sync + 'a;

/// Colour every cell of `grid` (which must share the DSM's west/north edges; its cells may be
/// finer) from the images of `cameras`, `load`ed band by band: each band of rows takes the
/// images of the views that can see it, at most `image_budget` bytes of them. Fails when the
/// views of one bucket row of cells alone need more.
pub fn true_orthophoto(
    grid: &MapGrid,
    frame: &LocalFrame,
    dsm: &DsmSurface,
    cameras: &[OrthoCamera],
    image_budget: u64,
    load: &ImageLoader,
) -> Result<Orthophoto, String> {
    let part = colour_rows(
        grid,
        frame,
        dsm,
        cameras,
        0..grid.height,
        image_budget,
        load,
    )?;
    assemble(vec![part], grid.height)
}

/// Whether `rows` can be one task's rows: inside the grid, and starting at a bucket edge (the
/// rows of one bucket share their candidate views).
pub fn task_rows_valid(rows: &std::ops::Range<usize>, height: usize) -> bool {
    rows.start.is_multiple_of(BUCKET) && rows.start < rows.end && rows.end <= height
}

/// Colour the cell `rows` of `grid` (see [`true_orthophoto`]): the pixels one pass over every
/// row gives for those rows, since a cell's colour depends only on the views that can see it
/// and on the whole DSM. `rows` must start at a multiple of 32 ([`task_rows`] cuts them).
pub fn colour_rows(
    grid: &MapGrid,
    frame: &LocalFrame,
    dsm: &DsmSurface,
    cameras: &[OrthoCamera],
    rows: std::ops::Range<usize>,
    image_budget: u64,
    load: &ImageLoader,
) -> Result<OrthoPart, String> {
    if !task_rows_valid(&rows, grid.height) {
        return Err(format!(
            "rows {}..{} are not a band of the {}-row orthophoto starting at a multiple of {BUCKET}",
            rows.start, rows.end, grid.height
        ));
    }
    let prepared: Vec<Prepared> = cameras.iter().map(Prepared::from).collect();
    let dsm_per_cell = grid.cell / dsm.grid.cell;
    let (lowest, top) = dsm.height_range();
    let bucket_rows = (rows.start / BUCKET)..rows.end.div_ceil(BUCKET);
    let buckets = footprint_buckets(grid, frame, (lowest, top), &prepared, &bucket_rows);
    let ctx = Context {
        frame,
        dsm,
        blocks: BlockMaxima::new(dsm),
        dsm_per_cell,
        top,
        views: prepared,
    };
    let across = grid.width.div_ceil(BUCKET);
    let row_views: Vec<Vec<usize>> = buckets
        .chunks(across)
        .map(|row| {
            let mut v: Vec<usize> = row.iter().flatten().copied().collect();
            v.sort_unstable();
            v.dedup();
            v
        })
        .collect();
    let bands = image_bands(&row_views, |i| cameras[i].image_bytes(), image_budget)?;
    let mut out = OrthoPart {
        rows: rows.clone(),
        pixels: Vec::with_capacity(grid.width * rows.len()),
        counts: OrthoCounts::default(),
        bands: bands.len(),
        used: Vec::new(),
        unread: Vec::new(),
    };
    let mut used = vec![false; cameras.len()];
    let mut unread = std::collections::BTreeMap::new();
    for band in bands {
        let loaded: Vec<(usize, Result<RgbImage, String>)> =
            band.views.par_iter().map(|&i| (i, load(i))).collect();
        let mut images: Vec<Option<&RgbImage>> = vec![None; cameras.len()];
        for (i, image) in &loaded {
            match image {
                Ok(image) => {
                    images[*i] = Some(image);
                    used[*i] = true;
                }
                Err(e) => {
                    unread.entry(*i).or_insert_with(|| e.clone());
                }
            }
        }
        // Band rows are bucket rows of this part; its cell rows, clipped to the part.
        let first = bucket_rows.start;
        let band_rows = ((first + band.rows.start) * BUCKET).max(rows.start)
            ..((first + band.rows.end) * BUCKET).min(rows.end);
        let coloured: Vec<(Vec<[u8; 4]>, OrthoCounts)> = band_rows
            .into_par_iter()
            .map(|y| {
                let row_buckets = &buckets[(y / BUCKET - first) * across..][..across];
                colour_row(&ctx, &images, row_buckets, grid.width, y)
            })
            .collect();
        for (row, c) in coloured {
            out.pixels.extend(row);
            out.counts.add(&c);
        }
    }
    out.used = (0..cameras.len()).filter(|&i| used[i]).collect();
    out.unread = unread.into_iter().collect();
    Ok(out)
}

/// The orthophoto of `height` rows from parts that cover its rows in order.
pub fn assemble(parts: Vec<OrthoPart>, height: usize) -> Result<Orthophoto, String> {
    let mut next = 0;
    let mut out = Orthophoto {
        pixels: Vec::new(),
        counts: OrthoCounts::default(),
        bands: 0,
        views_used: 0,
        unread: Vec::new(),
    };
    let mut used = std::collections::BTreeSet::new();
    let mut unread = std::collections::BTreeMap::new();
    for part in parts {
        if part.rows.start != next {
            return Err(format!(
                "orthophoto rows {}..{} follow row {next}: the parts do not cover it in order",
                part.rows.start, part.rows.end
            ));
        }
        next = part.rows.end;
        out.pixels.extend(part.pixels);
        out.counts.add(&part.counts);
        out.bands += part.bands;
        used.extend(part.used);
        for (i, e) in part.unread {
            unread.entry(i).or_insert(e);
        }
    }
    if next != height {
        return Err(format!(
            "the orthophoto's parts end at row {next}, it has {height}"
        ));
    }
    out.views_used = used.len();
    out.unread = unread.into_iter().collect();
    Ok(out)
}

/// The cell rows of `grid` cut into at most `tasks` parts of about equal work, each starting
/// at a multiple of 32 rows. A row's work is taken as its cells with a DSM height (the cells
/// that are coloured); the number of views that see them is left out, as a survey's overlap is
/// about even.
pub fn task_rows(grid: &MapGrid, dsm: &DsmSurface, tasks: usize) -> Vec<std::ops::Range<usize>> {
    let dsm_per_cell = grid.cell / dsm.grid.cell;
    let bucket_rows = grid.height.div_ceil(BUCKET);
    let weights: Vec<u64> = (0..bucket_rows)
        .into_par_iter()
        .map(|b| {
            let rows = (b * BUCKET)..((b + 1) * BUCKET).min(grid.height);
            let mut cells = 0u64;
            for y in rows {
                for x in 0..grid.width {
                    let h = dsm.height_at_cell(
                        ((x as f64 + 0.5) * dsm_per_cell) as i64,
                        ((y as f64 + 0.5) * dsm_per_cell) as i64,
                    );
                    cells += u64::from(h.is_some());
                }
            }
            // Every row costs a little (the row's pass), so empty rows still spread out.
            cells + 1
        })
        .collect();
    let total: u64 = weights.iter().sum();
    let tasks = tasks.clamp(1, bucket_rows.max(1));
    let mut cuts = vec![0usize];
    let mut acc = 0u64;
    for (b, w) in weights.iter().enumerate() {
        acc += w;
        let want = cuts.len() as u64;
        if cuts.len() < tasks && b + 1 < bucket_rows && acc * tasks as u64 >= want * total {
            cuts.push(b + 1);
        }
    }
    cuts.push(bucket_rows);
    cuts.windows(2)
        .map(|w| (w[0] * BUCKET)..(w[1] * BUCKET).min(grid.height))
        .collect()
}

/// A band: consecutive bucket rows and the views that may see them, ascending.
#[derive(Debug, PartialEq)]
struct ImageBand {
    rows: std::ops::Range<usize>,
    views: Vec<usize>,
}

/// Consecutive bucket rows grouped into bands whose views' images fit `budget` bytes, each
/// band as long as it can be.
fn image_bands(
    row_views: &[Vec<usize>],
    bytes: impl Fn(usize) -> u64,
    budget: u64,
) -> Result<Vec<ImageBand>, String> {
    let mut bands = Vec::new();
    let mut start = 0;
    let mut in_band = std::collections::BTreeSet::new();
    let close = |rows, in_band: &mut std::collections::BTreeSet<usize>| ImageBand {
        rows,
        views: std::mem::take(in_band).into_iter().collect(),
    };
    let mut band_bytes = 0u64;
    for (r, views) in row_views.iter().enumerate() {
        let row_bytes: u64 = views.iter().map(|&i| bytes(i)).sum();
        if row_bytes > budget {
            return Err(format!(
                "the {} views that see one block of {BUCKET} rows need {} of images, more than \
                 the {} allowed",
                views.len(),
                size_text(row_bytes),
                size_text(budget)
            ));
        }
        let added: u64 = views
            .iter()
            .filter(|i| !in_band.contains(*i))
            .map(|&i| bytes(i))
            .sum();
        if band_bytes + added > budget {
            bands.push(close(start..r, &mut in_band));
            start = r;
            band_bytes = row_bytes;
        } else {
            band_bytes += added;
        }
        in_band.extend(views.iter().copied());
    }
    if start < row_views.len() {
        bands.push(close(start..row_views.len(), &mut in_band));
    }
    Ok(bands)
}

/// A size for messages, in GiB, MiB or KiB, whichever is at least one.
pub fn size_text(bytes: u64) -> String {
    let kib = bytes as f64 / 1024.0;
    if kib >= 1024.0 * 1024.0 {
        format!("{:.2} GiB", kib / (1024.0 * 1024.0))
    } else if kib >= 1024.0 {
        format!("{:.1} MiB", kib / 1024.0)
    } else {
        format!("{kib:.1} KiB")
    }
}

/// One row of cells; `row_buckets`: the views that may see each bucket along it, of which
/// those with an image in `images` colour it.
fn colour_row(
    ctx: &Context,
    images: &[Option<&RgbImage>],
    row_buckets: &[Vec<usize>],
    width: usize,
    y: usize,
) -> (Vec<[u8; 4]>, OrthoCounts) {
    let mut counts = OrthoCounts::default();
    // One buffer of in-image views per row, not one allocation per cell.
    let mut seen = Vec::new();
    let row = (0..width)
        .map(|x| {
            let h = ctx.dsm.height_at_cell(
                ((x as f64 + 0.5) * ctx.dsm_per_cell) as i64,
                ((y as f64 + 0.5) * ctx.dsm_per_cell) as i64,
            );
            let Some(h) = h else {
                return [0; 4];
            };
            let cell = Cell {
                x: x as f64 + 0.5,
                y: y as f64 + 0.5,
                h,
            };
            let candidates = &row_buckets[x / BUCKET];
            colour_cell(ctx, images, &cell, candidates, &mut seen, &mut counts)
        })
        .collect();
    (row, counts)
}

/// An ortho cell: fractional ortho-grid coordinates of its centre and its DSM height.
struct Cell {
    x: f64,
    y: f64,
    h: f64,
}

/// Per bucket of ortho cells in `bucket_rows` (row by row), the views whose image can contain
/// one of its DSM points (corners of the bucket at the lowest and highest DSM heights,
/// projected), among those whose ground box meets the bucket's ([`ViewIndex`]).
fn footprint_buckets(
    grid: &MapGrid,
    frame: &LocalFrame,
    (lo, hi): (f64, f64),
    views: &[Prepared],
    bucket_rows: &std::ops::Range<usize>,
) -> Vec<Vec<usize>> {
    let across = grid.width.div_ceil(BUCKET);
    let ids = across * bucket_rows.start..across * bucket_rows.end;
    let corners: Vec<Vec<Vec3>> = ids
        .clone()
        .into_par_iter()
        .map(|b| {
            let (bx, by) = ((b % across * BUCKET) as f64, (b / across * BUCKET) as f64);
            let (ex, ey) = (
                ((b % across + 1) * BUCKET).min(grid.width) as f64,
                ((b / across + 1) * BUCKET).min(grid.height) as f64,
            );
            [(bx, by), (ex, by), (bx, ey), (ex, ey)]
                .iter()
                .flat_map(|&(x, y)| [frame.at(x, y, lo), frame.at(x, y, hi)])
                .collect()
        })
        .collect();
    // A cell's point lies within its bucket's corners up to the frame's curvature over one
    // bucket (micrometres): one cell of margin covers it many times.
    let margin = grid.cell;
    let boxes: Vec<XyBox> = corners.iter().map(|c| XyBox::around(c, margin)).collect();
    let Some(extent) = boxes.iter().copied().reduce(|a, b| a.union(&b)) else {
        return Vec::new();
    };
    let (zlo, zhi) = corners
        .iter()
        .flatten()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.z), b.max(p.z))
        });
    let ground: Vec<Option<XyBox>> = views
        .iter()
        .map(|v| view_ground_box(&v.w2c.inverse(), &v.k, (zlo - margin, zhi + margin), margin))
        .collect();
    let index = ViewIndex::new(ground, extent, 4.0 * BUCKET as f64 * grid.cell);
    corners
        .par_iter()
        .zip(&boxes)
        .map(|(corners, b)| {
            index
                .candidates(b)
                .into_iter()
                .filter(|&i| may_see(&views[i], corners))
                .collect()
        })
        .collect()
}

/// Whether the view's image may contain part of the box spanned by `corners`: some corner
/// projects inside, or the corners' projections straddle the image (a box larger than the
/// footprint). Conservative: false positives only cost time.
fn may_see(v: &Prepared, corners: &[Vec3]) -> bool {
    let (w, h) = (v.k.width as f64, v.k.height as f64);
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for c in corners {
        let p = v.w2c.apply(c);
        if p.z <= 0.0 {
            // A corner behind the camera: the box is large or beside it; keep the view.
            return true;
        }
        let (u, vv) = (v.k.fx * p.x / p.z + v.k.cx, v.k.fy * p.y / p.z + v.k.cy);
        lo = [lo[0].min(u), lo[1].min(vv)];
        hi = [hi[0].max(u), hi[1].max(vv)];
    }
    hi[0] >= 0.0 && hi[1] >= 0.0 && lo[0] < w && lo[1] < h
}

/// A view the cell's point falls in: nadir cosine, view index, image position, image.
type InImage<'a> = (f64, usize, f64, f64, &'a RgbImage);

fn colour_cell<'a>(
    ctx: &Context,
    images: &[Option<&'a RgbImage>],
    cell: &Cell,
    candidates: &[usize],
    seen: &mut Vec<InImage<'a>>,
    counts: &mut OrthoCounts,
) -> [u8; 4] {
    let (frame, views) = (ctx.frame, &ctx.views);
    let p = frame.at(cell.x, cell.y, cell.h);
    // In-image views with their nadir cosine and image position, most nadir first.
    seen.clear();
    // Views without an image (another band's, or unreadable) are not candidates.
    seen.extend(candidates.iter().filter_map(|&i| {
        let image = images[i]?;
        let v = &views[i];
        let q = v.w2c.apply(&p);
        let (u, vv) = v.k.project(&q)?;
        let inside = u >= 0.0 && vv >= 0.0 && u < v.k.width as f64 && vv < v.k.height as f64;
        let to_cam = v.centre - p;
        inside.then(|| (to_cam.z / to_cam.norm(), i, u, vv, image))
    }));
    if seen.is_empty() {
        return [0; 4];
    }
    seen.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let to_cells = frame.cells_per_metre(cell.x, cell.y, cell.h);
    let mut best: Option<f64> = None;
    let (mut sum, mut weights, mut used) = ([0f64; 3], 0f64, 0usize);
    for &(cosine, i, u, v, image) in seen.iter() {
        if best.is_some_and(|b| cosine < b - BLEND_COSINE) {
            break;
        }
        if hidden(ctx, &p, cell, &views[i].centre, &to_cells) {
            continue;
        }
        let b = *best.get_or_insert(cosine);
        let k = &views[i].k;
        let border = (u.min(k.width as f64 - u).min(v).min(k.height as f64 - v)
            / (BORDER_FEATHER * k.width.min(k.height) as f64))
            .clamp(1e-3, 1.0);
        let w = border * ((cosine - (b - BLEND_COSINE)) / BLEND_COSINE).clamp(1e-3, 1.0);
        let c = bilinear(image, u, v);
        for ch in 0..3 {
            sum[ch] += w * c[ch];
        }
        weights += w;
        used += 1;
    }
    counts.cells_coloured += 1;
    if used == 0 {
        counts.cells_all_hidden += 1;
        let (_, _, u, v, image) = seen[0];
        let c = bilinear(image, u, v);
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

#[cfg(test)]
mod tests {
    use super::*;
    use geoff3d_core::utm::{to_utm_in_zone, UtmZone};
    use geoff3d_core::{Geodetic, Mat3};

    #[test]
    fn bands_are_as_long_as_their_images_allow() {
        let rows = vec![vec![0, 1], vec![1, 2], vec![2, 3], vec![3]];
        let one = |_: usize| 1;
        let cut = |budget| -> Vec<_> {
            let bands = image_bands(&rows, one, budget).unwrap();
            bands.into_iter().map(|b| (b.rows, b.views)).collect()
        };
        assert_eq!(
            cut(2),
            vec![(0..1, vec![0, 1]), (1..2, vec![1, 2]), (2..4, vec![2, 3])]
        );
        assert_eq!(cut(3), vec![(0..2, vec![0, 1, 2]), (2..4, vec![2, 3])]);
        assert_eq!(cut(4), vec![(0..4, vec![0, 1, 2, 3])]);
        let err = image_bands(&rows, one, 1).unwrap_err();
        assert!(err.contains("the 2 views that see one block"), "{err}");
        assert_eq!(image_bands(&[], one, 1).unwrap(), vec![]);
    }

    /// Twelve nadir cameras 80 m over a 200 m × 150 m DSM with a 12 m block in it.
    struct Survey {
        grid: MapGrid,
        frame: LocalFrame,
        values: Vec<f32>,
        cameras: Vec<OrthoCamera>,
        images: Vec<RgbImage>,
    }

    fn survey() -> Survey {
        let origin = Geodetic::new(45.03, 7.62, 250.0);
        let zone = UtmZone::for_position(origin.lat, origin.lon);
        let o = to_utm_in_zone(&origin, zone);
        let grid = MapGrid {
            west: o.easting - 100.0,
            north: o.northing + 75.0,
            cell: 0.5,
            width: 400,
            height: 300,
        };
        let frame = LocalFrame::new(&grid, zone, origin);
        let values = (0..grid.width * grid.height)
            .map(|i| {
                let (x, y) = (i % grid.width, i / grid.width);
                let block = (150..190).contains(&x) && (120..160).contains(&y);
                let ground = 250.0 + 0.3 * ((x as f32 * 0.05).sin() + (y as f32 * 0.07).cos());
                if (300..310).contains(&x) && (40..45).contains(&y) {
                    f32::NAN // no height there
                } else if block {
                    ground + 12.0
                } else {
                    ground
                }
            })
            .collect();
        // Nadir: camera x east, y south, z down.
        let down = Mat3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
        let k = Pinhole::from_hfov_deg(60.0, 64, 48);
        let mut cameras = Vec::new();
        for y in [-50.0, 0.0, 50.0] {
            for x in [-75.0, -25.0, 25.0, 75.0] {
                cameras.push(OrthoCamera {
                    c2w: Se3::new(down, Vec3::new(x, y, 80.0)),
                    k,
                });
            }
        }
        let images = (0..cameras.len())
            .map(|i| RgbImage {
                width: 64,
                height: 48,
                data: (0..64 * 48 * 3)
                    .map(|j| ((j / 3 % 64 * 7 + j / 192 * 13 + i * 29 + j % 3 * 50) % 256) as u8)
                    .collect(),
            })
            .collect();
        Survey {
            grid,
            frame,
            values,
            cameras,
            images,
        }
    }

    #[test]
    fn the_view_index_keeps_every_view_that_sees_a_cell() {
        let s = survey();
        let dsm = DsmSurface {
            grid: &s.grid,
            values: &s.values,
            nodata: -9999.0,
        };
        // The nadir views, and views tilted 30°, 60° and 85° towards north and east.
        let mut cameras = s.cameras.clone();
        for (deg, x, y) in [
            (30.0, -60.0, -40.0),
            (60.0, 0.0, -120.0),
            (85.0, -150.0, 0.0),
        ] {
            let (c, sn) = (f64::to_radians(deg).cos(), f64::to_radians(deg).sin());
            let down = Mat3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
            let about_x = Mat3::new(1.0, 0.0, 0.0, 0.0, c, -sn, 0.0, sn, c);
            let about_y = Mat3::new(c, 0.0, sn, 0.0, 1.0, 0.0, -sn, 0.0, c);
            for r in [about_x * down, about_y * down] {
                cameras.push(OrthoCamera {
                    c2w: Se3::new(r, Vec3::new(x, y, 60.0)),
                    k: cameras[0].k,
                });
            }
        }
        let prepared: Vec<Prepared> = cameras.iter().map(Prepared::from).collect();
        let range = dsm.height_range();
        let (across, down) = (
            s.grid.width.div_ceil(BUCKET),
            s.grid.height.div_ceil(BUCKET),
        );
        let indexed = footprint_buckets(&s.grid, &s.frame, range, &prepared, &(0..down));
        let dsm_per_cell = s.grid.cell / dsm.grid.cell;
        let (mut kept, mut dropped) = (0, 0);
        for (b, views) in indexed.iter().enumerate() {
            let (bx, by) = (b % across * BUCKET, b / across * BUCKET);
            for (i, v) in prepared.iter().enumerate() {
                if views.contains(&i) {
                    kept += 1;
                    continue;
                }
                dropped += 1;
                for y in by..(by + BUCKET).min(s.grid.height) {
                    for x in bx..(bx + BUCKET).min(s.grid.width) {
                        let Some(h) = dsm.height_at_cell(
                            ((x as f64 + 0.5) * dsm_per_cell) as i64,
                            ((y as f64 + 0.5) * dsm_per_cell) as i64,
                        ) else {
                            continue;
                        };
                        let p = v.w2c.apply(&s.frame.at(x as f64 + 0.5, y as f64 + 0.5, h));
                        let inside = v.k.project(&p).is_some_and(|(u, w)| {
                            u >= 0.0 && w >= 0.0 && u < v.k.width as f64 && w < v.k.height as f64
                        });
                        assert!(!inside, "view {i} sees cell ({x}, {y}) of bucket {b}");
                    }
                }
            }
        }
        assert!(kept > 0 && dropped > kept, "kept {kept}, dropped {dropped}");
    }

    #[test]
    fn bands_of_rows_give_the_pixels_of_one_pass() {
        let s = survey();
        let dsm = DsmSurface {
            grid: &s.grid,
            values: &s.values,
            nodata: -9999.0,
        };
        let unreadable = 5;
        let loads = std::sync::atomic::AtomicUsize::new(0);
        let load = |i: usize| {
            loads.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            if i == unreadable {
                Err("IMG_0005.JPG: truncated".to_string())
            } else {
                Ok(s.images[i].clone())
            }
        };
        let run = |budget: u64| true_orthophoto(&s.grid, &s.frame, &dsm, &s.cameras, budget, &load);
        let whole = run(u64::MAX).unwrap();
        assert_eq!(whole.bands, 1);
        assert_eq!(loads.swap(0, std::sync::atomic::Ordering::Relaxed), 12);
        assert!(whole.counts.cells_coloured > 100_000, "{:?}", whole.counts);
        assert!(whole.counts.cells_blended > 0 && whole.counts.cells_all_hidden > 0);
        assert_eq!(whole.views_used, 11);
        assert_eq!(
            whole.unread,
            vec![(5, "IMG_0005.JPG: truncated".to_string())]
        );
        // Eight images at a time: the rows come in several bands, some images loaded twice.
        let banded = run(8 * s.cameras[0].image_bytes()).unwrap();
        assert!(banded.bands > 1, "{} bands", banded.bands);
        assert!(loads.load(std::sync::atomic::Ordering::Relaxed) > 12);
        assert!(banded.pixels == whole.pixels, "banded pixels differ");
        assert_eq!(banded.counts, whole.counts);
        assert_eq!(banded.views_used, whole.views_used);
        assert_eq!(banded.unread, whole.unread);
        // In parts of rows (as tasks colour them), put together: the same again.
        let parts = task_rows(&s.grid, &dsm, 4);
        assert!((3..=4).contains(&parts.len()), "{parts:?}");
        assert_eq!(
            task_rows(&s.grid, &dsm, 1000).len(),
            s.grid.height.div_ceil(32)
        );
        assert!(parts.iter().all(|r| task_rows_valid(r, s.grid.height)));
        assert_eq!(parts.last().unwrap().end, s.grid.height);
        let coloured: Vec<OrthoPart> = parts
            .iter()
            .rev()
            .map(|r| {
                colour_rows(
                    &s.grid,
                    &s.frame,
                    &dsm,
                    &s.cameras,
                    r.clone(),
                    u64::MAX,
                    &load,
                )
                .unwrap()
            })
            .collect();
        assert!(coloured[0].used.len() < 11, "a part needs only some views");
        let mut in_order = coloured.clone();
        in_order.reverse();
        let put = assemble(in_order, s.grid.height).unwrap();
        assert!(put.pixels == whole.pixels, "the parts' pixels differ");
        assert_eq!(put.counts, whole.counts);
        assert_eq!(put.views_used, whole.views_used);
        assert_eq!(put.unread, whole.unread);
        let err = assemble(coloured, s.grid.height).err().unwrap();
        assert!(err.contains("do not cover it in order"), "{err}");
        let err = colour_rows(&s.grid, &s.frame, &dsm, &s.cameras, 5..40, u64::MAX, &load);
        assert!(err.err().unwrap().contains("multiple of 32"));
        // Less than one bucket row's views: refused, saying why.
        let err = run(2 * s.cameras[0].image_bytes()).err().unwrap();
        assert!(
            err.contains("KiB of images, more than the 18.0 KiB allowed"),
            "{err}"
        );
    }
}
