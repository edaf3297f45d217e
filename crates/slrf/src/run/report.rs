//! `report.json`: versions, settings, seed, per-stage timings, peak memory, counts, excluded
//! views, failed chunks, every alignment transform with its validity flag, and notes.

use super::infer::{ChunkOutcome, ChunkStatus, InferSummary, IntrinsicsPolicy};
use super::outputs::Written;
use super::{RunRequest, RunSettings};
use crate::align::estimate::Estimate;
use crate::align::EdgeRecord;
use crate::error::SlrfError;
use geoff3d_core::predictor::Capabilities;
use geoff3d_core::Sim3;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Seconds per stage.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// Stages timed by the caller (scene loading, planning with footprints).
    pub before: Vec<(String, f64)>,
    /// The whole chunk loop (predictor, priors, artifacts, leaf anchoring).
    pub inference: f64,
    /// Pure predictor calls (chunks predicted in this process).
    pub predictor: f64,
    /// Artifact reads and writes in the chunk loop.
    pub chunk_io: f64,
    /// Post-alignment and global alignment.
    pub alignment: f64,
    pub fusion: f64,
    pub export: f64,
    /// points.copc.laz.
    #[serde(default)]
    pub copc: f64,
    /// The DSM, and the orthophoto (its images' decoding included).
    #[serde(default)]
    pub dsm: f64,
    #[serde(default)]
    pub orthophoto: f64,
    /// Everything inside `reconstruct`.
    pub run_total: f64,
}

/// One alignment transform in readable form.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TransformSummary {
    pub valid: bool,
    pub estimator: crate::align::estimate::Estimator,
    pub n_correspondences: usize,
    pub scale: f64,
    /// Rotation about z (deg) and remaining tilt (deg).
    pub yaw_deg: f64,
    pub tilt_deg: f64,
    pub translation: [f64; 3],
}

impl From<&Estimate> for TransformSummary {
    fn from(e: &Estimate) -> Self {
        let t: &Sim3 = &e.transform;
        let up = t.r * geoff3d_core::Vec3::z();
        TransformSummary {
            valid: e.valid,
            estimator: e.estimator,
            n_correspondences: e.n_correspondences,
            scale: t.s,
            yaw_deg: t.r[(1, 0)].atan2(t.r[(0, 0)]).to_degrees(),
            tilt_deg: up.z.clamp(-1.0, 1.0).acos().to_degrees(),
            translation: t.t.into(),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChunkReport {
    pub id: usize,
    pub key: String,
    pub status: ChunkStatus,
    pub error: Option<String>,
    pub views: usize,
    pub depth_priors: usize,
    pub leaf: Option<TransformSummary>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EdgeReport {
    pub node: String,
    pub anchor_chunks: usize,
    pub moved_chunks: usize,
    pub shared_views: usize,
    pub transform: TransformSummary,
    pub skipped: Option<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Counts {
    pub views_in_scene: usize,
    pub views_used: usize,
    pub views_excluded: usize,
    pub chunks: usize,
    pub chunks_predicted: usize,
    pub chunks_resumed: usize,
    pub chunks_failed: usize,
    pub cameras_written: usize,
    pub fused_input_points: u64,
    pub points: usize,
    pub colmap_points: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExcludedView {
    pub name: String,
    pub reason: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    pub generator: String,
    pub predictor: String,
    pub capabilities: Capabilities,
    pub fingerprint: String,
    pub seed: u64,
    pub settings: RunSettings,
    pub pipeline: crate::plan::Pipeline,
    pub frame: geoff3d_io::scene::Frame,
    pub voxel_m: f64,
    pub intrinsics: IntrinsicsPolicy,
    pub depth_cache: serde_json::Value,
    pub counts: Counts,
    pub timings_s: Timings,
    pub peak_rss_bytes: Option<u64>,
    pub excluded_views: Vec<ExcludedView>,
    pub failed_chunks: Vec<ChunkReport>,
    pub chunks: Vec<ChunkReport>,
    pub edges: Vec<EdgeReport>,
    pub global: TransformSummary,
    pub outputs: Written,
    pub extra: serde_json::Map<String, serde_json::Value>,
    pub notes: Vec<String>,
}

pub struct ReportParts<'a> {
    pub req: &'a RunRequest<'a>,
    pub fingerprint: &'a str,
    pub inferred: &'a InferSummary,
    pub edges: &'a [EdgeRecord],
    pub global: &'a Estimate,
    pub cloud_points: usize,
    pub fused_input_points: u64,
    pub voxel: f64,
    pub written: Written,
    pub timings: Timings,
    pub notes: Vec<String>,
}

fn chunk_report(o: &ChunkOutcome, views: usize) -> ChunkReport {
    ChunkReport {
        id: o.id,
        key: o.key.clone(),
        status: o.status,
        error: o.error.clone(),
        views,
        depth_priors: o.record.as_ref().map_or(0, |r| r.depth_priors),
        leaf: o.record.as_ref().map(|r| TransformSummary::from(&r.leaf)),
    }
}

pub fn build(p: ReportParts) -> RunReport {
    let req = p.req;
    let outcomes = &p.inferred.outcomes;
    let chunks: Vec<ChunkReport> = outcomes
        .iter()
        .zip(&req.plan.chunks)
        .map(|(o, c)| chunk_report(o, c.core_views.len() + c.seam_views.len()))
        .collect();
    let count = |s: ChunkStatus| outcomes.iter().filter(|o| o.status == s).count();
    let excluded_views: Vec<ExcludedView> = req
        .scene
        .views
        .iter()
        .filter_map(|v| {
            Some(ExcludedView {
                name: v.name.clone(),
                reason: v.excluded.clone()?,
            })
        })
        .chain(
            req.plan
                .views
                .iter()
                .filter(|v| !v.used && req.scene.views[v.scene_index].excluded.is_none())
                .map(|v| ExcludedView {
                    name: v.name.clone(),
                    reason: v.reason.clone().unwrap_or_else(|| "not planned".into()),
                }),
        )
        .collect();
    let caps = req.predictor.capabilities();
    let cache_on = req.settings.propagation && caps.depth_prior;
    RunReport {
        generator: super::generator(),
        predictor: req.predictor.name(),
        capabilities: caps,
        fingerprint: p.fingerprint.to_string(),
        seed: req.settings.seed,
        settings: req.settings.clone(),
        pipeline: req.plan.pipeline,
        frame: req.scene.frame,
        voxel_m: p.voxel,
        intrinsics: p.inferred.intrinsics,
        depth_cache: serde_json::json!({
            "enabled": cache_on,
            "units": "metres after the chunk's leaf anchoring scale (the reference stores the raw prediction)",
            "confidence_drop": req.settings.confidence_drop,
            "peak_entries": p.inferred.peak_cache_entries,
        }),
        counts: Counts {
            views_in_scene: req.scene.views.len(),
            views_used: req.plan.n_used(),
            views_excluded: excluded_views.len(),
            chunks: outcomes.len(),
            chunks_predicted: count(ChunkStatus::Predicted),
            chunks_resumed: count(ChunkStatus::Resumed),
            chunks_failed: count(ChunkStatus::Failed),
            cameras_written: p.written.cameras,
            fused_input_points: p.fused_input_points,
            points: p.cloud_points,
            colmap_points: p.written.colmap_points,
        },
        timings_s: p.timings,
        peak_rss_bytes: super::memory::peak_rss_bytes(),
        excluded_views,
        failed_chunks: chunks
            .iter()
            .filter(|c| c.status == ChunkStatus::Failed)
            .cloned()
            .collect(),
        chunks,
        edges: p
            .edges
            .iter()
            .map(|e| EdgeReport {
                node: e.node.clone(),
                anchor_chunks: e.anchor.len(),
                moved_chunks: e.moved.len(),
                shared_views: e.shared_views,
                transform: TransformSummary::from(&e.estimate),
                skipped: e.skipped.clone(),
            })
            .collect(),
        global: TransformSummary::from(p.global),
        outputs: p.written,
        extra: req.report_extra.clone(),
        notes: p.notes,
    }
}

pub fn write(path: &Path, r: &RunReport) -> Result<(), SlrfError> {
    let text = serde_json::to_string_pretty(r).map_err(|e| SlrfError::Run(e.to_string()))? + "\n";
    geoff3d_io::atomic::write_atomic(path, text.as_bytes())?;
    Ok(())
}
