//! Fusion as tasks of a staged run: `align` (after every chunk) aligns the chunks and cuts the
//! fusion grid into bands of tile rows (`fused/fusion.json`), `fuse` fuses one band from the
//! chunks that reach it (`fused/band_NNNNN.ply` and its `.json`), and the run's finish uses
//! the bands' clouds when all of them are there for the same chunks and transforms, in
//! place of fusing in its own process. The bands, one after the other, are the cloud the
//! whole-run fusion makes (`crate::fuse::tiles`), so the outputs are the same bytes either way.

use super::fusion::{default_bands, fuse_band, plan_bands, voxel_size, BandPlan, Fused};
use super::infer::ChunkOutcome;
use super::run_cloud::RunCloud;
use super::store::ChunkStore;
use super::{run_until_aligned, Progress, RunRequest};
use crate::error::SlrfError;
use geoff3d_core::Sim3;
use geoff3d_io::atomic::write_atomic;
use geoff3d_io::laz_parts::{compress_part, LazPart};
use geoff3d_io::ply::{ply_vertex_count, write_ply, CoordPrecision};
use geoff3d_io::run_alignment::read_run_alignment;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub const FUSED_DIR: &str = "fused";
pub const BANDS_FILE: &str = "fusion.json";

/// What a band task records beside its cloud.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(super) struct BandRecord {
    fingerprint: String,
    transforms: String,
    band: usize,
    points: usize,
    input_points: u64,
    missing_images: usize,
    /// The points of each tile row holding any (`Fused::rows`).
    rows: Vec<usize>,
    /// The band's part of `points.laz` (`band_NNNNN.lazpart`), when the scene is
    /// georeferenced and the part could be coded.
    laz: Option<LazPart>,
    /// The band's points in UTM for the COPC file's parts (`band_NNNNN.buckets`), when
    /// written.
    #[serde(default)]
    pub copc: Option<super::stage_copc::BandPoints>,
}

impl BandRecord {
    pub fn points(&self) -> usize {
        self.points
    }
}

pub(super) fn fused_dir(out: &Path) -> PathBuf {
    out.join(FUSED_DIR)
}

fn band_cloud_path(out: &Path, b: usize) -> PathBuf {
    fused_dir(out).join(format!("band_{b:05}.ply"))
}

fn band_laz_path(out: &Path, b: usize) -> PathBuf {
    fused_dir(out).join(format!("band_{b:05}.lazpart"))
}

fn band_record_path(out: &Path, b: usize) -> PathBuf {
    fused_dir(out).join(format!("band_{b:05}.json"))
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<(), SlrfError> {
    let text = serde_json::to_string_pretty(value).expect("serialises") + "\n";
    Ok(write_atomic(path, text.as_bytes())?)
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Option<T> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

/// Aligns a staged run whose chunks are all done and writes its band plan: `bands` bands, or
/// one per CHUNKS_PER_BAND chunks.
pub fn align(
    req: &RunRequest,
    bands: Option<usize>,
    progress: &(dyn Fn(&Progress) + Sync),
) -> Result<BandPlan, SlrfError> {
    super::stage::check_level(req)?;
    let run = run_until_aligned(req, progress)?;
    let voxel = voxel_size(
        &req.settings.fusion,
        &run.inferred.outcomes,
        &mut Vec::new(),
    );
    let usable = run
        .inferred
        .outcomes
        .iter()
        .filter(|o| o.status != super::infer::ChunkStatus::Failed)
        .count();
    let plan = plan_bands(
        &run.fingerprint,
        &run.inferred.outcomes,
        &run.aligned.final_,
        voxel,
        bands.unwrap_or_else(|| default_bands(usable)),
    );
    std::fs::create_dir_all(fused_dir(req.out))
        .map_err(|e| SlrfError::Run(format!("cannot create {}: {e}", req.out.display())))?;
    write_json(&fused_dir(req.out).join(BANDS_FILE), &plan)?;
    Ok(plan)
}

/// The band plan `align` wrote, for this run's settings.
pub fn band_plan(req: &RunRequest) -> Result<BandPlan, SlrfError> {
    let path = fused_dir(req.out).join(BANDS_FILE);
    let plan: BandPlan = read_json(&path).ok_or_else(|| {
        SlrfError::Run(format!(
            "{}: no readable band plan; run `geoff3d run align` first",
            path.display()
        ))
    })?;
    let fp = super::fingerprint(req.plan, &req.predictor.name(), req.settings);
    if plan.fingerprint != fp {
        return Err(SlrfError::Run(format!(
            "{}: made for other inputs or settings (fingerprint {} there, {fp} now)",
            path.display(),
            plan.fingerprint
        )));
    }
    Ok(plan)
}

/// What `fuse` did.
#[derive(Clone, Debug, PartialEq)]
pub enum BandTask {
    Fused {
        points: usize,
        chunks: usize,
    },
    /// Already fused for these chunks and transforms.
    Kept,
}

pub(super) fn band_done(out: &Path, b: usize, plan: &BandPlan) -> Option<BandRecord> {
    let r: BandRecord = read_json(&band_record_path(out, b))?;
    (r.fingerprint == plan.fingerprint && r.transforms == plan.transforms && r.band == b)
        .then_some(r)
}

/// Fuses band `b` of an aligned staged run; a band already fused is kept.
pub fn fuse(req: &RunRequest, b: usize) -> Result<BandTask, SlrfError> {
    let plan = band_plan(req)?;
    let Some(band) = plan.bands.get(b) else {
        return Err(SlrfError::Setting(format!(
            "band {b}: the run has bands 0 to {}",
            plan.bands.len().saturating_sub(1)
        )));
    };
    if band_done(req.out, b, &plan).is_some() {
        return Ok(BandTask::Kept);
    }
    let chunks_dir = req.out.join("chunks");
    let alignment = read_run_alignment(&chunks_dir)?;
    let transforms: Vec<Sim3> = alignment.chunks.iter().map(|c| c.final_transform).collect();
    if transforms.len() != req.plan.chunks.len() {
        return Err(SlrfError::Run(format!(
            "{}: {} chunks aligned, the plan has {}; run `geoff3d run align` again",
            chunks_dir.display(),
            transforms.len(),
            req.plan.chunks.len()
        )));
    }
    let store = ChunkStore::new(chunks_dir);
    let (fused, missing) = fuse_band(req, band, plan.voxel, &store, &transforms)?;
    let coding = super::outputs::laz_coding(req);
    let utm = coding.as_ref().map(|c| c.to_utm(&fused.cloud, &fused.rows));
    let laz = match (&coding, &utm) {
        (Some(c), Some(utm)) => band_laz_part(req, b, &fused, c, utm)?,
        _ => None,
    };
    let copc = match &utm {
        Some(utm) => super::stage_copc::write_band_points(req, b, &fused, utm)?,
        None => None,
    };
    let path = band_cloud_path(req.out, b);
    // Fused positions are f32 (the voxel cells), so 32-bit floats hold them exactly.
    write_ply(&path, &fused.cloud, CoordPrecision::Float)?;
    write_json(
        &band_record_path(req.out, b),
        &BandRecord {
            fingerprint: plan.fingerprint.clone(),
            transforms: plan.transforms.clone(),
            band: b,
            points: fused.cloud.len(),
            input_points: fused.n_input,
            missing_images: missing,
            rows: fused.rows,
            laz,
            copc,
        },
    )?;
    Ok(BandTask::Fused {
        points: fused.cloud.len(),
        chunks: band.chunks.len(),
    })
}

/// Codes band `b`'s points (`utm`: converted as the run converts them) as its part of
/// `points.laz` and writes it; `None` (the finish codes them) for points the file cannot hold.
fn band_laz_part(
    req: &RunRequest,
    b: usize,
    fused: &Fused,
    coding: &super::outputs::LazCoding,
    utm: &[[f64; 3]],
) -> Result<Option<LazPart>, SlrfError> {
    let path = band_laz_path(req.out, b);
    let colors = fused.cloud.colors.as_deref();
    let Ok((part, bytes)) = compress_part(&path, utm, colors, coding.offsets, &fused.rows) else {
        // The finish codes the whole cloud and reports what is wrong with it.
        return Ok(None);
    };
    write_atomic(&path, &bytes)?;
    Ok(Some(part))
}

/// The bands' fusion, its clouds on disk.
pub struct FusedBands {
    pub cloud: RunCloud,
    /// The points that went into the fusion.
    pub n_input: u64,
    /// The points of each tile row holding any, in order.
    pub rows: Vec<usize>,
    pub notes: Vec<String>,
    pub files: BandFiles,
}

/// The bands' files the run's point files are put together from.
pub struct BandFiles {
    /// Each band's cloud, in order.
    pub ply: Vec<PathBuf>,
    /// Each band's part of `points.laz`, in order, when every band has one.
    pub laz: Option<Vec<(PathBuf, LazPart)>>,
    /// The bands' points in UTM, bucketed, when every band holding points kept them.
    pub buckets: Option<super::stage_copc::BucketedCloud>,
}

/// The run's cloud from its fused bands (left on disk), when every band is there for exactly
/// these chunks, transforms and voxel; `None` otherwise (the caller fuses in its own process).
pub fn fused_bands(
    req: &RunRequest,
    fingerprint: &str,
    outcomes: &[ChunkOutcome],
    transforms: &[Sim3],
    voxel: f64,
) -> Result<Option<FusedBands>, SlrfError> {
    let Some(recorded) = read_json::<BandPlan>(&fused_dir(req.out).join(BANDS_FILE)) else {
        return Ok(None);
    };
    let now = plan_bands(
        fingerprint,
        outcomes,
        transforms,
        voxel,
        recorded.target_bands,
    );
    if recorded != now {
        return Ok(None);
    }
    let mut records = Vec::with_capacity(recorded.bands.len());
    for b in 0..recorded.bands.len() {
        match band_done(req.out, b, &recorded) {
            Some(r) => records.push(r),
            None => return Ok(None),
        }
    }
    // The clouds stay on disk (the outputs read what they need); their counts are checked.
    let mut bands = Vec::with_capacity(records.len());
    for (b, r) in records.iter().enumerate() {
        let path = band_cloud_path(req.out, b);
        let count = ply_vertex_count(&path)?;
        if count != r.points {
            return Err(SlrfError::Run(format!(
                "{}: {count} points, its record says {}; fuse the band again (`geoff3d run fuse`)",
                path.display(),
                r.points
            )));
        }
        bands.push((path, r.points));
    }
    let mut notes = vec![format!(
        "fused in {} bands of tile rows (`geoff3d run fuse`)",
        records.len()
    )];
    super::fusion::note_missing_images(records.iter().map(|r| r.missing_images).sum(), &mut notes);
    let laz = records
        .iter()
        .enumerate()
        .map(|(b, r)| Some((band_laz_path(req.out, b), r.laz.clone()?)))
        .collect();
    Ok(Some(FusedBands {
        cloud: RunCloud::of_bands(bands),
        n_input: records.iter().map(|r| r.input_points).sum(),
        rows: records
            .iter()
            .flat_map(|r| r.rows.iter().copied())
            .collect(),
        notes,
        files: BandFiles {
            ply: (0..records.len())
                .map(|b| band_cloud_path(req.out, b))
                .collect(),
            laz,
            buckets: super::stage_copc::bucketed_cloud(req.out, &records),
        },
    }))
}
