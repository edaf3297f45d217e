//! `points.copc.laz` as part tasks of a staged run. A fusion band also keeps its points in
//! UTM, bucketed by squares of the ground (`fused/band_NNNNN.buckets`); `run copc RUN PART`
//! codes one part of the octree, the columns of nodes over some squares of the ground,
//! from the bands' buckets that reach them (`fused/copc_NNNNN.part`); `run finish` puts the
//! parts together, coding only the few nodes above the columns, when every part is there for
//! the same bands, and otherwise writes the file from the cloud. The bytes are the same either
//! way ([`geoff3d_io::copc::assemble_copc`]).

use super::fusion::{BandPlan, Fused};
use super::stage_fuse::{band_done, band_plan, fused_dir, BandRecord};
use super::RunRequest;
use crate::error::SlrfError;
use crate::maps::copc::{copc_report, CopcReport, COPC_FILE};
use crate::maps::heights::{las_wkt, Heights};
use geoff3d_core::hash::fnv1a64;
use geoff3d_core::utm::UtmZone;
use geoff3d_io::copc::{
    assemble_copc, gather_columns, plan_columns, read_part, write_bucketed, write_part, BucketFile,
    CopcFrame, PartFile,
};
use geoff3d_io::las::{finite_extent, widen_extent, EMPTY_EXTENT};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Edge of the buckets' ground squares: small beside a part's columns (hundreds of metres
/// on a survey of a few square kilometres), so a part reads little beyond them.
const BUCKET_EDGE_M: f64 = 16.0;

/// What a band records of the points it kept for the COPC parts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BandPoints {
    /// The smallest and largest UTM coordinate of the band's points on each axis.
    pub extent: [[f64; 3]; 2],
    pub colors: bool,
}

fn buckets_path(out: &Path, b: usize) -> PathBuf {
    fused_dir(out).join(format!("band_{b:05}.buckets"))
}

fn part_path(out: &Path, k: usize) -> PathBuf {
    fused_dir(out).join(format!("copc_{k:05}.part"))
}

/// Keeps band `b`'s points (`utm`: as the run converts them) for the COPC parts, when the run
/// writes a COPC file; `None` when it does not, or for points LAS cannot store (the finish
/// then writes the file from the cloud and says what is wrong).
pub(super) fn write_band_points(
    req: &RunRequest,
    b: usize,
    fused: &Fused,
    utm: &[[f64; 3]],
) -> Result<Option<BandPoints>, SlrfError> {
    if !req.settings.copc || utm.is_empty() {
        return Ok(None);
    }
    let Some(extent) = finite_extent(utm) else {
        return Ok(None);
    };
    let colors = fused.cloud.colors.as_deref();
    write_bucketed(&buckets_path(req.out, b), utm, colors, BUCKET_EDGE_M)?;
    Ok(Some(BandPoints {
        extent,
        colors: colors.is_some(),
    }))
}

/// The fusion bands' points in UTM (as the run converts them), in their bucketed files.
pub struct BucketedCloud {
    pub files: Vec<PathBuf>,
    /// The smallest and largest coordinate on each axis.
    pub extent: [[f64; 3]; 2],
}

/// The bucketed files of `records`' bands, when every band holding points kept them and its
/// file holds as many as it fused.
pub(super) fn bucketed_cloud(out: &Path, records: &[BandRecord]) -> Option<BucketedCloud> {
    let kept = kept_points(records).ok()?;
    let files = kept
        .sources
        .iter()
        .map(|&(b, points)| {
            open_checked(out, b, points)
                .ok()
                .map(|_| buckets_path(out, b))
        })
        .collect::<Option<Vec<_>>>()?;
    (!files.is_empty()).then_some(BucketedCloud {
        files,
        extent: kept.extent,
    })
}

/// What the bands kept for the COPC file, together.
struct KeptPoints {
    /// The bands holding points, with their counts: their bucketed files are the cloud's.
    sources: Vec<(usize, u64)>,
    extent: [[f64; 3]; 2],
    points: u64,
    colors: bool,
}

/// The union of what `records`' bands kept, refused when a band holding points kept none.
fn kept_points(records: &[BandRecord]) -> Result<KeptPoints, NoParts> {
    let mut extent = EMPTY_EXTENT;
    let mut colors = None;
    let mut points = 0u64;
    let mut sources = Vec::new();
    for (b, r) in records.iter().enumerate() {
        let Some(kept) = &r.copc else {
            if r.points() == 0 {
                continue;
            }
            return Err(NoParts::NotWanted(format!(
                "band {b} kept no points for them (a local scene, or points LAS cannot store)"
            )));
        };
        if colors.is_some_and(|c| c != kept.colors) {
            return Err(NoParts::Unusable("bands with and without colours".into()));
        }
        colors = Some(kept.colors);
        points += r.points() as u64;
        sources.push((b, r.points() as u64));
        extent = widen_extent(&extent, &kept.extent);
    }
    Ok(KeptPoints {
        sources,
        extent,
        points,
        colors: colors.unwrap_or(false),
    })
}

/// Band `b`'s bucketed file, refused when it does not hold the `points` its band recorded.
fn open_checked(out: &Path, b: usize, points: u64) -> Result<BucketFile, SlrfError> {
    let file = BucketFile::open(&buckets_path(out, b))?;
    if file.points != points {
        return Err(SlrfError::Run(format!(
            "{}: {} points, band {b} recorded {points}; fuse the band again \
             (`geoff3d run fuse`)",
            file.path().display(),
            file.points
        )));
    }
    Ok(file)
}

/// What every part and the finish agree on.
struct CopcPlan {
    frame: CopcFrame,
    split: u32,
    parts: usize,
    /// Of the bands' records, the parts' count and split: written into each part and
    /// checked when it is read.
    key: u64,
    /// The bands holding points, with their counts: their bucketed files are the cloud's.
    sources: Vec<(usize, u64)>,
}

/// Why the parts cannot be made or used.
pub enum NoParts {
    /// The run writes no COPC file, or its bands kept no points for it.
    NotWanted(String),
    Unusable(String),
}

/// The parts' plan of a run whose bands are all fused and kept their points for it.
fn copc_plan(req: &RunRequest, plan: &BandPlan) -> Result<CopcPlan, NoParts> {
    if !req.settings.copc {
        return Err(NoParts::NotWanted(
            "the run writes no points.copc.laz (--no-copc)".into(),
        ));
    }
    let mut records: Vec<BandRecord> = Vec::with_capacity(plan.bands.len());
    for b in 0..plan.bands.len() {
        let Some(r) = band_done(req.out, b, plan) else {
            return Err(NoParts::Unusable(format!(
                "band {b} is not fused for this alignment (`geoff3d run fuse RUN {b}`)"
            )));
        };
        records.push(r);
    }
    let kept = kept_points(&records)?;
    let frame = CopcFrame::new(
        &req.out.join(COPC_FILE),
        kept.extent,
        kept.points,
        kept.colors,
    )
    .map_err(|e| NoParts::Unusable(e.to_string()))?;
    let parts = plan.bands.len();
    let split = frame.split_level(parts);
    let recorded = serde_json::to_string(&records).expect("serialises");
    let key = fnv1a64(
        recorded
            .bytes()
            .chain((parts as u64).to_le_bytes())
            .chain(split.to_le_bytes()),
    );
    Ok(CopcPlan {
        frame,
        split,
        parts,
        key,
        sources: kept.sources,
    })
}

/// The bucketed files of the bands holding points, in band order, each checked against the
/// points its band recorded.
fn bucket_files(req: &RunRequest, cp: &CopcPlan) -> Result<Vec<BucketFile>, SlrfError> {
    cp.sources
        .iter()
        .map(|&(b, points)| open_checked(req.out, b, points))
        .collect()
}

/// What `copc` did.
#[derive(Clone, Debug, PartialEq)]
pub enum CopcTask {
    Coded {
        points: usize,
        columns: usize,
    },
    /// Already coded for these bands.
    Kept,
    /// Nothing to code: why.
    NotWanted(String),
}

/// Codes part `k` of the COPC file of a staged run whose bands are fused; a part already
/// coded for the same bands is kept.
pub fn copc_part(req: &RunRequest, k: usize) -> Result<CopcTask, SlrfError> {
    let plan = band_plan(req)?;
    if k >= plan.bands.len() {
        return Err(SlrfError::Setting(format!(
            "COPC part {k}: the run has parts 0 to {} (one per fusion band)",
            plan.bands.len().saturating_sub(1)
        )));
    }
    let cp = match copc_plan(req, &plan) {
        Ok(cp) => cp,
        Err(NoParts::NotWanted(why)) => return Ok(CopcTask::NotWanted(why)),
        Err(NoParts::Unusable(why)) => {
            return Err(SlrfError::Run(format!("COPC part {k}: {why}")));
        }
    };
    let path = part_path(req.out, k);
    if read_part(&path, cp.key).is_ok() {
        return Ok(CopcTask::Kept);
    }
    let sources = bucket_files(req, &cp)?;
    let columns = plan_columns(&cp.frame, cp.split, cp.parts, &sources).swap_remove(k);
    let gathered = gather_columns(&cp.frame, cp.split, &columns, &sources)?;
    write_part(&path, cp.key, &cp.frame, cp.split, gathered.points())?;
    Ok(CopcTask::Coded {
        points: gathered.xyz.len(),
        columns: columns.len(),
    })
}

/// A COPC file put together.
pub(super) struct Assembled {
    pub report: CopcReport,
    pub parts: usize,
}

/// `points.copc.laz` of a run whose cloud is its bands', put together from its parts.
pub(super) fn assemble(req: &RunRequest, heights: &Heights) -> Result<Assembled, NoParts> {
    let plan = band_plan(req).map_err(|e| NoParts::Unusable(e.to_string()))?;
    let cp = copc_plan(req, &plan)?;
    let paths: Vec<PathBuf> = (0..cp.parts).map(|k| part_path(req.out, k)).collect();
    if !paths.iter().any(|p| p.exists()) {
        return Err(NoParts::NotWanted("no part was coded".into()));
    }
    let parts = paths
        .iter()
        .map(|p| read_part(p, cp.key))
        .collect::<Result<Vec<PartFile>, _>>()
        .map_err(|e| NoParts::Unusable(e.to_string()))?;
    let Some(origin) = req.scene.frame.origin() else {
        return Err(NoParts::NotWanted("the scene frame is local".into()));
    };
    let zone = UtmZone::for_position(origin.lat, origin.lon);
    let wkt = las_wkt(zone, heights.vertical);
    let s = assemble_copc(&req.out.join(COPC_FILE), &cp.frame, &wkt, &parts)
        .map_err(|e| NoParts::Unusable(e.to_string()))?;
    Ok(Assembled {
        report: copc_report(&s, zone, heights),
        parts: parts.len(),
    })
}
