//! The fusion stage of a run (SPEC-SLRF §7): every usable chunk's confident core-view points,
//! moved by its final transform, streamed into the tiled voxel grid in chunk order. A run can
//! also fuse in bands of tile rows (`geoff3d run fuse`, one task per band, on any machine):
//! each chunk records the box of its points, so a band reads only the chunks that reach it,
//! and the bands' clouds, one after the other, are the cloud the whole-run fusion makes.

use super::infer::{ChunkOutcome, ChunkStatus};
use super::store::ChunkStore;
use super::RunRequest;
use crate::align::ViewSource;
use crate::error::SlrfError;
use crate::fuse::tiles::{tile_row, FusedPoint, TiledGrid, TILE_ROWS};
use crate::fuse::FusionSettings;
use geoff3d_core::depth_map::{confidence_mask_at, for_each_unprojected};
use geoff3d_core::{Sim3, Vec3};
use geoff3d_io::chunk_artifact::ArtifactView;
use geoff3d_io::ply::PointCloud;
use geoff3d_io::rgb::read_rgb_at;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Chunks per fusion band by default when a run is fused in bands.
pub const CHUNKS_PER_BAND: usize = 16;

/// The default number of bands for a run of `usable` chunks.
pub fn default_bands(usable: usize) -> usize {
    usable.div_ceil(CHUNKS_PER_BAND).max(1)
}

/// Voxel edge: the setting, or 2× the median GSD of the chunks.
pub fn voxel_size(s: &FusionSettings, outcomes: &[ChunkOutcome], notes: &mut Vec<String>) -> f64 {
    if let Some(v) = s.voxel {
        return v;
    }
    let gsd: Vec<f64> = outcomes
        .iter()
        .filter_map(|o| o.record.as_ref()?.median_gsd)
        .collect();
    match geoff3d_core::stats::median(&gsd) {
        Some(g) if g > 0.0 => {
            notes.push(format!(
                "voxel auto: 2 × median GSD {:.4} m = {:.4} m",
                g,
                2.0 * g
            ));
            2.0 * g
        }
        _ => {
            notes.push("voxel auto: no GSD known, used 0.05 m".into());
            0.05
        }
    }
}

/// The pixels of a view that fusion keeps (its confidence threshold known), unprojected in
/// the chunk's frame, handed to `f` with their pixel index, row by row.
fn for_each_fused_pixel(v: &ArtifactView, threshold: Option<f32>, f: impl FnMut(usize, Vec3)) {
    let keep = confidence_mask_at(&v.depth, &v.confidence, threshold);
    for_each_unprojected(&v.c2w, &v.pixel_rays(), &v.depth, Some(&keep), 1, f);
}

/// A box: min and max corners.
pub type Bounds = [[f64; 3]; 2];

/// Per core view (with its confidence threshold), the box (chunk frame) of the points fusion
/// takes from it; `None` for a view with none.
pub fn core_view_bounds(views: &[(&ArtifactView, Option<f32>)]) -> Vec<Option<Bounds>> {
    views
        .par_iter()
        .map(|&(v, threshold)| {
            let mut b = [[f64::INFINITY; 3], [f64::NEG_INFINITY; 3]];
            let mut any = false;
            for_each_fused_pixel(v, threshold, |_, p| {
                any = true;
                for k in 0..3 {
                    b[0][k] = b[0][k].min(p[k]);
                    b[1][k] = b[1][k].max(p[k]);
                }
            });
            any.then_some(b)
        })
        .collect()
}

/// Tile rows, first and last (inclusive).
pub type Rows = (i64, i64);

/// The tile rows a box's points can reach after transform `t`: the rows of its eight
/// corners, moved, widened by a voxel against rounding; all rows when the box is not finite.
pub fn box_rows(b: &Bounds, t: &Sim3, voxel: f64) -> Rows {
    let ys: Vec<f64> = (0..8)
        .map(|c| {
            let corner = Vec3::new(b[c & 1][0], b[(c >> 1) & 1][1], b[(c >> 2) & 1][2]);
            t.apply(&corner).y
        })
        .collect();
    let lo = ys.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !(lo.is_finite() && hi.is_finite()) {
        return (-TILE_ROWS, TILE_ROWS);
    }
    (tile_row(lo - voxel, voxel), tile_row(hi + voxel, voxel))
}

/// The rows a chunk's points can reach: the union over its core views (`None`: it has no
/// points); all rows when its views' boxes were not recorded (an older artifact).
pub fn chunk_rows(views: Option<&[Option<Bounds>]>, t: &Sim3, voxel: f64) -> Option<Rows> {
    let Some(views) = views else {
        return Some((-TILE_ROWS, TILE_ROWS));
    };
    views
        .iter()
        .flatten()
        .map(|b| box_rows(b, t, voxel))
        .reduce(|a, b| (a.0.min(b.0), a.1.max(b.1)))
}

/// Which core views of the chunks a band reads: those whose boxes reach its rows
/// (`first..end`); a view whose box is not recorded is read.
pub struct ViewFilter {
    pub first: i64,
    pub end: i64,
    pub voxel: f64,
    /// Per chunk of the stream, its core views' boxes when recorded.
    pub bounds: Vec<Option<Vec<Option<Bounds>>>>,
}

impl ViewFilter {
    fn reads(&self, nth_chunk: usize, core_pos: usize, t: &Sim3) -> bool {
        let Some(Some(boxes)) = self.bounds.get(nth_chunk) else {
            return true;
        };
        boxes.get(core_pos).is_none_or(|b| {
            b.as_ref().is_some_and(|b| {
                let (a, z) = box_rows(b, t, self.voxel);
                a < self.end && z >= self.first
            })
        })
    }
}

/// The confident core-view points of chunk `k` in the scene frame (transform `t`), per core
/// view, with a flag for views whose image could not be read (their points are grey).
fn chunk_points(
    req: &RunRequest,
    store: &ChunkStore,
    k: usize,
    t: &Sim3,
    reads: &(dyn Fn(usize) -> bool + Sync),
) -> Result<Vec<(Vec<FusedPoint>, bool)>, SlrfError> {
    let c = &req.plan.chunks[k];
    // The core views fusion reads (in core order), the others not decoded at all.
    let core: Vec<(usize, usize, usize)> = c
        .all_views()
        .into_iter()
        .enumerate()
        .filter(|(_, i)| c.core_views.contains(i))
        .enumerate()
        .filter(|&(nth, _)| reads(nth))
        .map(|(nth, (pos, i))| (nth, pos, i))
        .collect();
    let positions: Vec<usize> = core.iter().map(|&(_, pos, _)| pos).collect();
    let views = store.views_at(k, &positions).map_err(SlrfError::Run)?;
    let n_core = c.core_views.len();
    let mut per_core: Vec<(Vec<FusedPoint>, bool)> =
        (0..n_core).map(|_| (Vec::new(), false)).collect();
    let fused: Vec<(usize, (Vec<FusedPoint>, bool))> = core
        .par_iter()
        .zip(&views)
        .map(|(&(nth, pos, i), v)| {
            let rgb = req.scene.views[i]
                .image_path
                .as_ref()
                .and_then(|p| read_rgb_at(p, v.depth.width, v.depth.height).ok());
            let drop = req.settings.confidence_drop;
            let threshold = store.confidence_threshold(k, pos, v, drop);
            // Room for every pixel (a view keeps most): no regrowth while it fills.
            let mut pts: Vec<FusedPoint> = Vec::with_capacity(v.depth.data.len());
            for_each_fused_pixel(v, threshold, |pix, p| {
                let q = t.apply(&p);
                let colour = rgb.as_ref().map_or([160, 160, 160], |im| {
                    let o = 3 * pix;
                    [im.data[o], im.data[o + 1], im.data[o + 2]]
                });
                pts.push(([q.x, q.y, q.z], colour, v.confidence.data[pix]));
            });
            // Only a view with points has grey points to report.
            let grey = rgb.is_none() && !pts.is_empty();
            (nth, (pts, grey))
        })
        .collect();
    // A view none of whose points can fall in the band being fused stays empty.
    for (nth, points) in fused {
        per_core[nth] = points;
    }
    Ok(per_core)
}

/// Streams the points of `chunks` (in this order) into `grid`; returns, per chunk and core
/// view, whether the view's points are grey (no readable image). Two stages overlap: a producer thread reads each chunk's artifact
/// and images and unprojects its points, while this thread adds the previous chunk's points
/// (in chunk order, so the output does not depend on timing). At most two chunks of points
/// are in memory.
fn stream_into(
    req: &RunRequest,
    chunks: &[usize],
    store: &ChunkStore,
    transforms: &[Sim3],
    filter: Option<&ViewFilter>,
    grid: &mut TiledGrid,
) -> Result<Vec<Vec<bool>>, SlrfError> {
    let mut missing_images = Vec::with_capacity(chunks.len());
    std::thread::scope(|scope| -> Result<(), SlrfError> {
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        scope.spawn(move || {
            for (nth, &k) in chunks.iter().enumerate() {
                let t = &transforms[k];
                let reads = |core_pos: usize| filter.is_none_or(|f| f.reads(nth, core_pos, t));
                let points = chunk_points(req, store, k, t, &reads);
                let failed = points.is_err();
                if tx.send(points).is_err() || failed {
                    break;
                }
            }
        });
        for points in rx {
            let (views, no_image): (Vec<Vec<FusedPoint>>, Vec<bool>) = points?.into_iter().unzip();
            missing_images.push(no_image);
            grid.add_views(&views);
        }
        Ok(())
    })?;
    Ok(missing_images)
}

fn usable(outcomes: &[ChunkOutcome]) -> Vec<usize> {
    (0..outcomes.len())
        .filter(|&k| outcomes[k].status != ChunkStatus::Failed)
        .collect()
}

pub fn note_missing_images(missing_images: usize, notes: &mut Vec<String>) {
    if missing_images > 0 {
        notes.push(format!(
            "{missing_images} core views had no readable image: their points are grey"
        ));
    }
}

/// A fused cloud, before any `--max-points` cap.
pub struct Fused {
    pub cloud: PointCloud,
    /// Points offered to the grid within its range.
    pub n_input: u64,
    /// The points of each tile row holding any, in order: the runs `points.laz` is coded in
    /// (`geoff3d_io::laz_parts`), the same for the whole run as for its bands.
    pub rows: Vec<usize>,
}

/// The whole run's fusion in this process.
pub fn fuse_run(
    req: &RunRequest,
    outcomes: &[ChunkOutcome],
    store: &ChunkStore,
    transforms: &[Sim3],
    voxel: f64,
    notes: &mut Vec<String>,
) -> Result<Fused, SlrfError> {
    let mut grid = TiledGrid::new(voxel, req.settings.fusion.keep);
    let missing = stream_into(req, &usable(outcomes), store, transforms, None, &mut grid)?;
    note_missing_images(missing.iter().flatten().filter(|&&m| m).count(), notes);
    if grid.n_outside() > 0 {
        notes.push(format!(
            "{} points lay outside the fusion grid's range (±{:.0} km at this voxel) and were not fused",
            grid.n_outside(),
            crate::fuse::VOXEL_RANGE as f64 * voxel / 1000.0
        ));
    }
    let n_input = grid.n_input();
    let (cloud, rows) = grid.into_cloud_and_rows();
    Ok(Fused {
        cloud,
        n_input,
        rows,
    })
}

/// The `--max-points` cap: a seeded subsample, in order, with the points each row keeps.
/// `None`: no cap applied (the cloud is the fused one).
pub fn cap_points(
    req: &RunRequest,
    cloud: &super::run_cloud::RunCloud,
    rows: &[usize],
    notes: &mut Vec<String>,
) -> Result<Option<(PointCloud, Vec<usize>)>, SlrfError> {
    let s = req.settings;
    let Some(max) = s.fusion.max_points.filter(|&m| cloud.len() > m) else {
        return Ok(None);
    };
    let mut rng = geoff3d_core::rng::rng_for(s.seed, geoff3d_core::rng::Stage::Fusion, 0);
    let keep = geoff3d_core::rng::choose_sorted(&mut rng, cloud.len(), max);
    notes.push(format!(
        "--max-points: kept {max} of {} fused points",
        cloud.len()
    ));
    let rows = kept_per_row(rows, &keep);
    Ok(Some((cloud.at(&keep)?, rows)))
}

/// How many of `keep` (sorted indices) fall in each run of `rows` (lengths); runs left empty
/// are dropped.
fn kept_per_row(rows: &[usize], keep: &[usize]) -> Vec<usize> {
    let mut out = Vec::with_capacity(rows.len());
    let (mut end, mut k) = (0, 0);
    for &len in rows {
        end += len;
        let start = k;
        while k < keep.len() && keep[k] < end {
            k += 1;
        }
        if k > start {
            out.push(k - start);
        }
    }
    out
}

/// One band of a fusion in bands: tile rows `first..end` and the chunks that reach them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Band {
    pub first_row: i64,
    pub end_row: i64,
    pub chunks: Vec<usize>,
}

/// How a run is fused in bands (`fusion.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BandPlan {
    pub fingerprint: String,
    /// Digest of the usable chunks' final transforms: bands fused for other transforms (a
    /// chunk predicted again since) are not used.
    pub transforms: String,
    pub voxel: f64,
    /// Bands asked for (fewer when the chunks span fewer tile rows).
    pub target_bands: usize,
    /// The bands, south to north; together they cover every tile row of the grid.
    pub bands: Vec<Band>,
}

/// Cuts the tile rows into `target_bands` bands (fewer when the chunks span fewer rows),
/// balancing the chunks' row spans (a chunk counts 1 spread over its rows).
pub fn plan_bands(
    fingerprint: &str,
    outcomes: &[ChunkOutcome],
    transforms: &[Sim3],
    voxel: f64,
    target_bands: usize,
) -> BandPlan {
    let chunks = usable(outcomes);
    let rows: Vec<(usize, (i64, i64))> = chunks
        .iter()
        .map(|&k| {
            let bounds = outcomes[k]
                .record
                .as_ref()
                .and_then(|r| r.core_view_bounds.as_deref());
            (k, chunk_rows(bounds, &transforms[k], voxel))
        })
        .filter_map(|(k, r)| Some((k, r?)))
        .collect();
    // Load per row where chunks start and stop (difference array over the rows in use).
    let lo = rows.iter().map(|r| r.1 .0).min().unwrap_or(0);
    let hi = rows.iter().map(|r| r.1 .1).max().unwrap_or(0);
    let span = (hi - lo + 1) as usize;
    let mut load = vec![0.0f64; span + 1];
    for &(_, (a, b)) in &rows {
        let w = 1.0 / (b - a + 1) as f64;
        load[(a - lo) as usize] += w;
        load[(b - lo + 1) as usize] -= w;
    }
    let n_bands = target_bands.clamp(1, span);
    let target = chunks.len() as f64 / n_bands as f64;
    let mut cuts = Vec::new();
    let (mut density, mut acc) = (0.0, 0.0);
    for (i, d) in load.iter().take(span).enumerate() {
        density += d;
        acc += density;
        if acc >= target * (cuts.len() + 1) as f64 && cuts.len() + 1 < n_bands && i + 1 < span {
            cuts.push(lo + i as i64 + 1);
        }
    }
    let mut edges = vec![-TILE_ROWS];
    edges.extend(cuts);
    edges.push(TILE_ROWS + 1);
    let bands = edges
        .windows(2)
        .map(|e| Band {
            first_row: e[0],
            end_row: e[1],
            chunks: rows
                .iter()
                .filter(|(_, (a, b))| *a < e[1] && *b >= e[0])
                .map(|r| r.0)
                .collect(),
        })
        .collect();
    BandPlan {
        fingerprint: fingerprint.to_string(),
        transforms: transforms_digest(&chunks, transforms),
        voxel,
        target_bands,
        bands,
    }
}

/// FNV-1a over the chunk ids and the bits of their transforms.
fn transforms_digest(chunks: &[usize], transforms: &[Sim3]) -> String {
    let words = chunks.iter().flat_map(|&k| {
        let t = &transforms[k];
        let values = std::iter::once(t.s)
            .chain(t.r.iter().copied())
            .chain(t.t.iter().copied());
        std::iter::once(k as u64).chain(values.map(f64::to_bits))
    });
    let h = geoff3d_core::hash::fnv1a64(words.flat_map(u64::to_le_bytes));
    format!("{h:016x}")
}

/// The core views' boxes chunk `k`'s artifact recorded (its header alone is read).
fn recorded_view_bounds(store: &ChunkStore, k: usize) -> Option<Vec<Option<Bounds>>> {
    let meta = geoff3d_io::chunk_artifact::ChunkArtifact::read_meta(&store.path(k)).ok()?;
    serde_json::from_value::<super::infer::ChunkRecord>(meta.extra)
        .ok()?
        .core_view_bounds
}

/// One band's fusion: its cloud, its points offered, and how many of its core views had no
/// readable image.
pub fn fuse_band(
    req: &RunRequest,
    band: &Band,
    voxel: f64,
    store: &ChunkStore,
    transforms: &[Sim3],
) -> Result<(Fused, usize), SlrfError> {
    let mut grid = TiledGrid::band(
        voxel,
        req.settings.fusion.keep,
        band.first_row,
        band.end_row,
    );
    let filter = ViewFilter {
        first: band.first_row,
        end: band.end_row,
        voxel,
        bounds: band
            .chunks
            .iter()
            .map(|&k| recorded_view_bounds(store, k))
            .collect(),
    };
    let missing = stream_into(
        req,
        &band.chunks,
        store,
        transforms,
        Some(&filter),
        &mut grid,
    )?;
    // A grey view is reported by the band holding its first row (several bands read it).
    let missing = missing
        .iter()
        .zip(&band.chunks)
        .zip(&filter.bounds)
        .map(|((grey, &k), boxes)| {
            grey.iter()
                .enumerate()
                .filter(|&(pos, &g)| {
                    let first = boxes
                        .as_ref()
                        .and_then(|b| b.get(pos).copied().flatten())
                        .map(|b| box_rows(&b, &transforms[k], voxel).0);
                    g && first.is_none_or(|r| (band.first_row..band.end_row).contains(&r))
                })
                .count()
        })
        .sum();
    let n_input = grid.n_input();
    let (cloud, rows) = grid.into_cloud_and_rows();
    Ok((
        Fused {
            cloud,
            n_input,
            rows,
        },
        missing,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_capped_cloud_keeps_the_points_of_each_row_it_keeps() {
        assert_eq!(kept_per_row(&[3, 2, 4], &[0, 2, 6, 7, 8]), vec![2, 3]);
        assert_eq!(kept_per_row(&[3, 2, 4], &[3, 4]), vec![2]);
        assert_eq!(kept_per_row(&[3, 2, 4], &[]), Vec::<usize>::new());
    }

    #[test]
    fn a_moved_box_gives_the_rows_of_its_corners() {
        let b = [[0.0, 0.0, 0.0], [10.0, 100.0, 5.0]];
        // voxel 0.05: a tile row is 2^TILE_SHIFT × 0.05 m.
        let row = |y: f64| tile_row(y, 0.05);
        assert_eq!(
            box_rows(&b, &Sim3::identity(), 0.05),
            (row(-0.05), row(100.05))
        );
        let moved = Sim3 {
            t: Vec3::new(0.0, 1000.0, 0.0),
            ..Sim3::identity()
        };
        assert_eq!(box_rows(&b, &moved, 0.05), (row(999.95), row(1100.05)));
        let views = [
            Some(b),
            None,
            Some([[0.0, 2000.0, 0.0], [1.0, 2001.0, 1.0]]),
        ];
        assert_eq!(
            chunk_rows(Some(&views), &moved, 0.05),
            Some((row(999.95), row(3001.05)))
        );
        assert_eq!(chunk_rows(Some(&[None]), &moved, 0.05), None);
        assert_eq!(
            chunk_rows(None, &moved, 0.05),
            Some((-TILE_ROWS, TILE_ROWS))
        );
    }
}
