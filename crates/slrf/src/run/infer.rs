//! Centre-out inference (SPEC-SLRF §4–§5): chunks in plan order, each with the priors the
//! predictor accepts (translation, rotation, intrinsics, cached depth), normalised, predicted
//! (retried once), de-normalised, anchored to the priors, written to `chunks/` atomically and
//! fed back into the depth cache. A chunk whose artifact is already on disk (resume) is read
//! instead of predicted, which replays the cache exactly.

use super::depth_cache::DepthCache;
use super::levels::{level_ranges, propagation_levels, PropagationOrder};
use super::normalise::Normalisation;
use super::pipeline::{read_images, ArtifactWriter, ChunkImages, Prefetch};
use super::{Progress, RunSettings};
use crate::align::estimate::{Estimate, Estimator};
use crate::align::leaf_align;
use crate::plan::{Plan, PlanChunk};
use geoff3d_core::camera::working_size;
use geoff3d_core::depth_map::{confidence_mask_at, confidence_threshold};
use geoff3d_core::predictor::{Capabilities, ChunkInput, ChunkView, Map2, OutputFrame, Predictor};
use geoff3d_core::stats::{median, quantile_of_f32_values};
use geoff3d_core::{Pinhole, Vec3};
use geoff3d_io::chunk_artifact::{
    ArtifactMeta, ArtifactView, ArtifactViewMeta, ChunkArtifact, ARTIFACT_VERSION,
};
use geoff3d_io::depth::resize_nearest;
use geoff3d_io::Scene;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

/// Patch size the working resolution is rounded to (the networks' ViT patch).
pub const PATCH: u32 = 14;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChunkStatus {
    Predicted,
    Resumed,
    Failed,
}

/// Per-chunk record stored in the artifact's `extra` and in the report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChunkRecord {
    pub leaf: Estimate,
    /// Median ground sampling distance of the chunk's views (m per pixel), when known.
    pub median_gsd: Option<f64>,
    pub depth_priors: usize,
    pub intrinsics_prior: bool,
    /// Per core view, the box (min, max corners, in the artifact's frame) of the points fusion
    /// takes from it, so that a fusion band reads only the chunks and views that reach it.
    #[serde(default)]
    pub core_view_bounds: Option<Vec<Option<super::fusion::Bounds>>>,
    /// Every view's confidence threshold at the run's drop, found at inference so that the
    /// depth cache, the alignment and the fusion do not each find it again (absent in older
    /// artifacts).
    #[serde(default)]
    pub confidence_thresholds: Option<RecordedThresholds>,
    /// Seconds of the predictor call in this process (not stored in the artifact, so that an
    /// artifact written twice is byte-identical; 0 for a chunk read back).
    #[serde(skip)]
    pub predict_seconds: f64,
    pub attempts: usize,
}

/// The confidence thresholds ([`confidence_threshold`]) of a chunk's views, in input order,
/// at one drop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecordedThresholds {
    pub drop: f64,
    pub per_view: Vec<Option<f32>>,
}

impl ChunkRecord {
    /// View `pos`'s confidence threshold at `drop`: the recorded one when it was recorded at
    /// that drop, else found from the view's maps.
    pub fn confidence_threshold(&self, pos: usize, view: &ArtifactView, drop: f64) -> Option<f32> {
        match &self.confidence_thresholds {
            Some(r) if r.drop.to_bits() == drop.to_bits() && pos < r.per_view.len() => {
                r.per_view[pos]
            }
            _ => confidence_threshold(&view.depth, &view.confidence, drop),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChunkOutcome {
    pub id: usize,
    pub key: String,
    pub status: ChunkStatus,
    pub error: Option<String>,
    pub record: Option<ChunkRecord>,
    pub io_seconds: f64,
}

/// How intrinsics reach the predictor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IntrinsicsPolicy {
    /// Every view's intrinsics are known and given as a ray prior.
    Known,
    /// Unknown, one shared camera: recovered from the first chunk and given to the others.
    Bootstrap,
    /// Not given (unknown and not shared, or the predictor takes none).
    NotGiven,
}

pub fn intrinsics_policy(scene: &Scene, plan: &Plan, caps: &Capabilities) -> IntrinsicsPolicy {
    if !caps.intrinsics_prior {
        return IntrinsicsPolicy::NotGiven;
    }
    let used: Vec<usize> = plan
        .views
        .iter()
        .filter(|v| v.used)
        .map(|v| v.scene_index)
        .collect();
    if used.iter().all(|&i| scene.views[i].intrinsics.is_some()) {
        return IntrinsicsPolicy::Known;
    }
    let size = |i: usize| (scene.views[i].width, scene.views[i].height);
    if used.iter().all(|&i| size(i) == size(used[0])) {
        IntrinsicsPolicy::Bootstrap
    } else {
        IntrinsicsPolicy::NotGiven
    }
}

/// One working size for every view of a chunk (the networks take one size per pass): the
/// working size of the chunk's most common image size (ties: the larger image, then the
/// earlier view). Views of other sizes are resized to it, their intrinsics scaled per axis.
pub fn chunk_working_size(scene: &Scene, views: &[usize], max_side: u32) -> (u32, u32) {
    let mut counts: Vec<((u32, u32), usize)> = Vec::new();
    for &i in views {
        let size = (scene.views[i].width, scene.views[i].height);
        match counts.iter_mut().find(|(s, _)| *s == size) {
            Some((_, n)) => *n += 1,
            None => counts.push((size, 1)),
        }
    }
    // `max_by_key` keeps the last maximum: iterate in reverse so the earliest size wins ties.
    let (w, h) = counts
        .iter()
        .rev()
        .max_by_key(|((w, h), n)| (*n, *w as u64 * *h as u64))
        .map(|(s, _)| *s)
        .unwrap_or((0, 0));
    working_size(w, h, max_side, PATCH)
}

/// De-normalised views and their frame, or why the chunk failed.
type Predicted = Result<(Vec<ArtifactView>, OutputFrame), String>;

/// State carried from chunk to chunk.
pub struct InferState {
    cache: Option<DepthCache>,
    policy: IntrinsicsPolicy,
    bootstrap_k: Option<Pinhole>,
    pub notes: Vec<String>,
    pub peak_cache_entries: usize,
}

pub struct InferContext<'a> {
    pub scene: &'a Scene,
    pub plan: &'a Plan,
    pub predictor: &'a dyn Predictor,
    pub settings: &'a RunSettings,
    pub chunks_dir: &'a Path,
    pub fingerprint: &'a str,
    pub resume: bool,
}

impl InferContext<'_> {
    fn leaf_estimator(&self, frame: OutputFrame) -> Estimator {
        match (frame, self.settings.leaf) {
            // Gravity cannot be trusted in an arbitrary frame: only a full Sim(3) places it.
            (OutputFrame::Arbitrary, Estimator::GaSim | Estimator::None) => Estimator::Sim3,
            (_, e) => e,
        }
    }

    fn build_input(
        &self,
        chunk: &PlanChunk,
        views: &[usize],
        state: &InferState,
        (w, h): (u32, u32),
        images: ChunkImages,
    ) -> Result<(ChunkInput, usize, bool), String> {
        // Views of another size than the chunk's are resized to it (see chunk_working_size).
        let caps = self.predictor.capabilities();
        let priors: Vec<Vec3> = views
            .iter()
            .map(|&i| {
                self.scene.views[i].translation_prior.ok_or_else(|| {
                    format!("view {} has no translation prior", self.scene.views[i].name)
                })
            })
            .collect::<Result<_, _>>()?;
        let norm = Normalisation::from_priors(&priors);
        let mut images = images?;
        let mut n_depth = 0;
        let mut with_k = false;
        let mut cviews = Vec::with_capacity(views.len());
        for (pos, &i) in views.iter().enumerate() {
            let v = &self.scene.views[i];
            let image = images[pos].take();
            let intrinsics = match state.policy {
                IntrinsicsPolicy::Known => v.intrinsics.map(|k| k.resized(w, h)),
                IntrinsicsPolicy::Bootstrap => {
                    state.bootstrap_k.filter(|k| (k.width, k.height) == (w, h))
                }
                IntrinsicsPolicy::NotGiven => None,
            };
            with_k |= intrinsics.is_some();
            let depth_prior = match (&state.cache, caps.depth_prior) {
                (Some(cache), true) => cache.get(i).map(|d| {
                    n_depth += 1;
                    // z-depth does not change when an image is resized (same camera,
                    // scaled intrinsics): a map cached at another size is resampled.
                    let resized;
                    let d = if (d.width, d.height) == (w, h) {
                        d
                    } else {
                        resized = resize_nearest(d, w, h);
                        &resized
                    };
                    let inv = (1.0 / norm.scale.max(1e-8)) as f32;
                    Map2 {
                        width: w,
                        height: h,
                        data: d.data.iter().map(|&z| z * inv).collect(),
                    }
                }),
                _ => None,
            };
            cviews.push(ChunkView {
                name: v.name.clone(),
                scene_index: i,
                width: w,
                height: h,
                image,
                translation_prior: caps.translation_prior.then(|| norm.forward(&priors[pos])),
                rotation_prior: if caps.rotation_prior {
                    v.rotation_prior
                } else {
                    None
                },
                intrinsics,
                depth_prior,
                is_core: chunk.core_views.contains(&i),
            });
        }
        Ok((
            ChunkInput {
                chunk_id: chunk.id,
                seed: self.settings.seed,
                centre: norm.centre,
                scale: norm.scale,
                views: cviews,
            },
            n_depth,
            with_k,
        ))
    }

    /// The artifact of a predicted chunk: its views, leaf anchoring and record.
    #[allow(clippy::too_many_arguments)]
    fn artifact_of(
        &self,
        chunk: &PlanChunk,
        views: &[usize],
        input: &ChunkInput,
        pred: Vec<ArtifactView>,
        frame: OutputFrame,
        n_depth: usize,
        with_k: bool,
        attempts: usize,
    ) -> ChunkArtifact {
        let centres: Vec<Vec3> = pred.iter().map(|v| v.c2w.t).collect();
        let priors: Vec<Vec3> = views
            .iter()
            .map(|&i| {
                self.scene.views[i]
                    .translation_prior
                    .expect("checked when building the input")
            })
            .collect();
        let leaf = leaf_align(
            &centres,
            &priors,
            self.leaf_estimator(frame),
            self.settings.seed,
            chunk.id,
        );
        let drop = self.settings.confidence_drop;
        let thresholds: Vec<Option<f32>> = pred
            .par_iter()
            .map(|v| confidence_threshold(&v.depth, &v.confidence, drop))
            .collect();
        let core: Vec<(&ArtifactView, Option<f32>)> = pred
            .iter()
            .zip(&thresholds)
            .zip(&input.views)
            .filter(|(_, v)| v.is_core)
            .map(|((p, &t), _)| (p, t))
            .collect();
        let record = ChunkRecord {
            leaf,
            median_gsd: median_gsd(&pred),
            depth_priors: n_depth,
            intrinsics_prior: with_k,
            core_view_bounds: Some(super::fusion::core_view_bounds(&core)),
            confidence_thresholds: Some(RecordedThresholds {
                drop,
                per_view: thresholds,
            }),
            predict_seconds: 0.0,
            attempts,
        };
        ChunkArtifact {
            meta: ArtifactMeta {
                version: ARTIFACT_VERSION,
                chunk_id: chunk.id,
                key: chunk.key.clone(),
                predictor: self.predictor.name(),
                frame,
                norm_centre: input.centre.into(),
                norm_scale: input.scale,
                run_fingerprint: self.fingerprint.to_string(),
                views: input
                    .views
                    .iter()
                    .map(|v| ArtifactViewMeta {
                        name: v.name.clone(),
                        scene_index: v.scene_index,
                        is_core: v.is_core,
                        width: v.width,
                        height: v.height,
                    })
                    .collect(),
                extra: serde_json::to_value(&record).expect("record serialises"),
            },
            views: pred,
        }
    }

    /// Build one chunk's input from `state`, predict it and anchor it: its artifact and the
    /// predictor's seconds, or why not.
    fn predict_chunk(
        &self,
        chunk: &PlanChunk,
        views: &[usize],
        state: &InferState,
        size: (u32, u32),
        images: ChunkImages,
    ) -> Result<(ChunkArtifact, f64), String> {
        let (input, n_depth, with_k) = self.build_input(chunk, views, state, size, images)?;
        match self.predict(&input) {
            (Err(e), attempts, _) => {
                Err(format!("prediction failed after {attempts} attempts: {e}"))
            }
            (Ok((pred, frame)), attempts, seconds) => Ok((
                self.artifact_of(chunk, views, &input, pred, frame, n_depth, with_k, attempts),
                seconds,
            )),
        }
    }

    /// Predict and de-normalise one chunk, retrying once.
    fn predict(&self, input: &ChunkInput) -> (Predicted, usize, f64) {
        let norm = Normalisation {
            centre: input.centre,
            scale: input.scale,
        };
        let mut last = String::new();
        let mut seconds = 0.0;
        for attempt in 1..=2 {
            let t0 = Instant::now();
            let out = self.predictor.predict(input);
            seconds += t0.elapsed().as_secs_f64();
            match out {
                Err(e) => last = e.to_string(),
                Ok(p) if p.views.len() != input.views.len() => {
                    last = format!(
                        "{} predictions for {} views",
                        p.views.len(),
                        input.views.len()
                    )
                }
                Ok(p) => {
                    let views: Option<Vec<ArtifactView>> = p
                        .views
                        .par_iter()
                        .zip(&input.views)
                        .map(|(vp, cv)| {
                            norm.denormalise(vp).filter(|a| {
                                (a.depth.width, a.depth.height) == (cv.width, cv.height)
                            })
                        })
                        .collect();
                    match views {
                        Some(v) => return (Ok((v, p.frame)), attempt, seconds),
                        None => last = "non-finite or mis-sized prediction".into(),
                    }
                }
            }
        }
        (Err(last), 2, seconds)
    }
}

fn median_gsd(views: &[ArtifactView]) -> Option<f64> {
    let per_view: Vec<f64> = views
        .par_iter()
        .filter_map(|v| {
            let d = v.depth.data.iter().copied().filter(|&z| z > 0.0);
            Some(quantile_of_f32_values(d, 0.5)? / v.intrinsics.fx)
        })
        .collect();
    median(&per_view)
}

/// What inference did, for the report.
pub struct InferSummary {
    pub outcomes: Vec<ChunkOutcome>,
    pub intrinsics: IntrinsicsPolicy,
    pub notes: Vec<String>,
    pub peak_cache_entries: usize,
}

/// Run (or read back) every chunk in order. While the predictor runs a chunk, the next
/// chunk's images are decoded and the last artifact is written beside it (see `pipeline`).
pub fn run_chunks(ctx: &InferContext, progress: &(dyn Fn(&Progress) + Sync)) -> InferSummary {
    let plan = ctx.plan;
    let caps = ctx.predictor.capabilities();
    let all: Vec<Vec<usize>> = plan.chunks.iter().map(|c| c.all_views()).collect();
    let mut state = InferState {
        cache: (ctx.settings.propagation && caps.depth_prior).then(|| DepthCache::new(&all)),
        policy: intrinsics_policy(ctx.scene, plan, &caps),
        bootstrap_k: None,
        notes: Vec::new(),
        peak_cache_entries: 0,
    };
    let total_views: usize = all.iter().map(Vec::len).sum();
    let mut views_done = 0;
    let mut outcomes = Vec::with_capacity(plan.chunks.len());
    let artifact_path =
        |k: usize| geoff3d_io::chunk_artifact::artifact_path(ctx.chunks_dir, plan.chunks[k].id);
    // A chunk is predicted unless a resumed run finds its artifact; only those get their images
    // decoded ahead.
    let will_predict = |k: usize| !(ctx.resume && artifact_path(k).exists());
    let size_of = |k: usize| chunk_working_size(ctx.scene, &all[k], ctx.settings.max_side);
    let levels = (ctx.settings.propagation_order == PropagationOrder::Level)
        .then(|| propagation_levels(&plan.chunks));
    let level_ranges = levels.as_deref().map(level_ranges).unwrap_or_default();
    // Parallel chunks need a rule that does not depend on which of them finishes first.
    let workers = if levels.is_some() {
        ctx.settings.workers.max(1)
    } else {
        1
    };
    let mut pending: Vec<ChunkUpdate> = Vec::new();
    let mut ready: HashMap<usize, Result<(ChunkArtifact, f64), String>> = HashMap::new();
    std::thread::scope(|scope| {
        let writer = ArtifactWriter::start(scope);
        let mut prefetch: Option<Prefetch> = None;
        for (k, chunk) in plan.chunks.iter().enumerate() {
            if let Some(levels) = &levels {
                if let Some(&(first, end)) = level_ranges.iter().find(|r| r.0 == k) {
                    // A new level: the previous level's chunks reach the cache together, then
                    // this level's chunks are predicted from that state, `workers` at a time.
                    for update in pending.drain(..) {
                        apply_update(&mut state, update);
                    }
                    if workers > 1 && end - first > 1 {
                        ready =
                            predict_level(ctx, &state, &all, first..end, workers, &will_predict);
                    }
                    debug_assert!(levels[first..end].iter().all(|&l| l == levels[first]));
                }
            }
            let views = &all[k];
            let path = artifact_path(k);
            let mut io_seconds = 0.0;
            let mut status = ChunkStatus::Predicted;
            let mut artifact: Option<ChunkArtifact> = None;
            let mut error = None;
            let mut predict_seconds = 0.0;
            if ctx.resume && path.exists() {
                let t0 = Instant::now();
                match ChunkArtifact::read(&path) {
                    Ok(a)
                        if a.meta.run_fingerprint == ctx.fingerprint
                            && a.meta
                                .views
                                .iter()
                                .map(|v| v.scene_index)
                                .eq(views.iter().copied()) =>
                    {
                        artifact = Some(a);
                        status = ChunkStatus::Resumed;
                    }
                    Ok(_) => state.notes.push(format!(
                        "chunk {}: artifact from other settings, predicted again",
                        chunk.id
                    )),
                    Err(e) => state.notes.push(format!(
                        "chunk {}: unreadable artifact ({e}), predicted again",
                        chunk.id
                    )),
                }
                io_seconds += t0.elapsed().as_secs_f64();
            }
            if artifact.is_none() {
                let (w, h) = size_of(k);
                let resized = views
                    .iter()
                    .filter(|&&i| {
                        let v = &ctx.scene.views[i];
                        working_size(v.width, v.height, ctx.settings.max_side, PATCH) != (w, h)
                    })
                    .count();
                if resized > 0 {
                    state.notes.push(format!(
                        "chunk {}: {resized} views of another image size resized to the chunk's {w}×{h} (intrinsics scaled per axis)",
                        chunk.id
                    ));
                }
                let result = match ready.remove(&k) {
                    Some(r) => r,
                    None => {
                        let images = prefetch.take().and_then(|p| p.take(k)).unwrap_or_else(|| {
                            read_images(ctx.scene, views, (w, h), caps.needs_images)
                        });
                        if caps.needs_images && workers == 1 {
                            prefetch =
                                (k + 1..plan.chunks.len())
                                    .find(|&j| will_predict(j))
                                    .map(|j| {
                                        Prefetch::start(
                                            scope,
                                            j,
                                            ctx.scene,
                                            all[j].clone(),
                                            size_of(j),
                                        )
                                    });
                        }
                        ctx.predict_chunk(chunk, views, &state, (w, h), images)
                    }
                };
                match result {
                    Ok((a, seconds)) => {
                        artifact = Some(a);
                        predict_seconds = seconds;
                    }
                    Err(e) => error = Some(e),
                }
            }
            let record = artifact
                .as_ref()
                .and_then(|a| serde_json::from_value::<ChunkRecord>(a.meta.extra.clone()).ok())
                .map(|r| ChunkRecord {
                    predict_seconds,
                    ..r
                });
            if let Some(cache) = state.cache.as_mut() {
                cache.chunk_done(views);
            }
            if let (Some(a), Some(r)) = (&artifact, &record) {
                let update = chunk_update(&state, a, r, ctx.settings.confidence_drop);
                match levels {
                    // Seen by the next level's chunks only.
                    Some(_) => pending.push(update),
                    None => apply_update(&mut state, update),
                }
            }
            views_done += views.len();
            let failed = artifact.is_none() || record.is_none();
            if failed && error.is_none() {
                error = Some("artifact metadata unreadable".into());
            }
            if let (ChunkStatus::Predicted, Some(a)) = (status, artifact) {
                // Written while the next chunk predicts. The depth cache already holds this
                // chunk's maps, so if the write fails the later chunks keep the priors they
                // took from it; the chunk itself is reported failed below.
                writer.submit(k, path, a);
            }
            outcomes.push(ChunkOutcome {
                id: chunk.id,
                key: chunk.key.clone(),
                status: if failed { ChunkStatus::Failed } else { status },
                error,
                record,
                io_seconds,
            });
            progress(&Progress::Chunk {
                done: k + 1,
                total: plan.chunks.len(),
                views_done,
                views_total: total_views,
                failed,
            });
        }
        for written in writer.finish() {
            let outcome = &mut outcomes[written.index];
            outcome.io_seconds += written.seconds;
            if let Some(e) = written.error {
                outcome.status = ChunkStatus::Failed;
                outcome.error = Some(e);
            }
        }
    });
    if let Some(c) = &state.cache {
        state.peak_cache_entries = c.peak_entries();
    }
    InferSummary {
        outcomes,
        intrinsics: state.policy,
        notes: state.notes,
        peak_cache_entries: state.peak_cache_entries,
    }
}

/// What a finished chunk gives the later ones: its confident depth maps for the cache (metres,
/// after its leaf scale) and, while intrinsics are being bootstrapped, its mean camera.
struct ChunkUpdate {
    chunk_id: usize,
    offers: Vec<(usize, Map2, bool)>,
    intrinsics: Option<Pinhole>,
}

fn chunk_update(state: &InferState, a: &ChunkArtifact, r: &ChunkRecord, drop: f64) -> ChunkUpdate {
    let offers = if state.cache.is_some() {
        let s = r.leaf.transform.s as f32;
        // Masks in parallel; the cache takes them in view order (core/seam precedence).
        let maps: Vec<Map2> = a
            .views
            .par_iter()
            .enumerate()
            .map(|(pos, v)| {
                let threshold = r.confidence_threshold(pos, v, drop);
                let keep = confidence_mask_at(&v.depth, &v.confidence, threshold);
                let data = v
                    .depth
                    .data
                    .iter()
                    .zip(&keep)
                    .map(|(&z, &k)| if k { z * s } else { 0.0 })
                    .collect();
                Map2 {
                    width: v.depth.width,
                    height: v.depth.height,
                    data,
                }
            })
            .collect();
        a.meta
            .views
            .iter()
            .zip(maps)
            .map(|(m, map)| (m.scene_index, map, m.is_core))
            .collect()
    } else {
        Vec::new()
    };
    let bootstrapping = state.policy == IntrinsicsPolicy::Bootstrap && state.bootstrap_k.is_none();
    ChunkUpdate {
        chunk_id: a.meta.chunk_id,
        offers,
        intrinsics: bootstrapping.then(|| mean_intrinsics(a)).flatten(),
    }
}

/// Element-wise mean over a chunk's valid intrinsics (all views share one camera).
fn mean_intrinsics(a: &ChunkArtifact) -> Option<Pinhole> {
    let ks: Vec<&Pinhole> = a
        .views
        .iter()
        .map(|v| &v.intrinsics)
        .filter(|k| k.is_valid())
        .collect();
    let first = ks.first()?;
    let n = ks.len() as f64;
    let mean = |f: fn(&Pinhole) -> f64| ks.iter().map(|k| f(k)).sum::<f64>() / n;
    Some(Pinhole::new(
        mean(|k| k.fx),
        mean(|k| k.fy),
        mean(|k| k.cx),
        mean(|k| k.cy),
        first.width,
        first.height,
    ))
}

fn apply_update(state: &mut InferState, u: ChunkUpdate) {
    if let Some(cache) = state.cache.as_mut() {
        for (view, map, is_core) in u.offers {
            cache.offer(view, map, is_core);
        }
    }
    if let (Some(k), None) = (u.intrinsics, state.bootstrap_k) {
        state.notes.push(format!(
            "intrinsics unknown: recovered from chunk {} (fx {:.2}, fy {:.2}, cx {:.2}, cy {:.2} at {}×{}) and given to later chunks",
            u.chunk_id, k.fx, k.fy, k.cx, k.cy, k.width, k.height
        ));
        state.bootstrap_k = Some(k);
    }
}

/// The chunks `range` of one level predicted from the same state, `workers` at a time (the
/// ones a resumed run has on disk are left to the loop). Keyed by chunk index.
fn predict_level(
    ctx: &InferContext,
    state: &InferState,
    all: &[Vec<usize>],
    range: std::ops::Range<usize>,
    workers: usize,
    will_predict: &(dyn Fn(usize) -> bool + Sync),
) -> HashMap<usize, Result<(ChunkArtifact, f64), String>> {
    let caps = ctx.predictor.capabilities();
    let todo: Vec<usize> = range.filter(|&k| will_predict(k)).collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new(HashMap::new());
    std::thread::scope(|scope| {
        for _ in 0..workers.min(todo.len()) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(&k) = todo.get(i) else { break };
                let size = chunk_working_size(ctx.scene, &all[k], ctx.settings.max_side);
                let images = read_images(ctx.scene, &all[k], size, caps.needs_images);
                let r = ctx.predict_chunk(&ctx.plan.chunks[k], &all[k], state, size, images);
                results.lock().expect("no worker panicked").insert(k, r);
            });
        }
    });
    results.into_inner().expect("no worker panicked")
}

/// One chunk of a staged run (`geoff3d run chunk`), as the level-synchronous loop would predict
/// it: the state is rebuilt from the artifacts of `deps` (the chunks of earlier levels it takes
/// priors or intrinsics from, ascending; all on disk), then the chunk is predicted. Returns the
/// artifact and the predictor's seconds.
pub fn predict_staged_chunk(
    ctx: &InferContext,
    k: usize,
    deps: &[usize],
) -> Result<(ChunkArtifact, f64), String> {
    let plan = ctx.plan;
    let caps = ctx.predictor.capabilities();
    let views = plan.chunks[k].all_views();
    let mut state = InferState {
        cache: (ctx.settings.propagation && caps.depth_prior)
            .then(|| DepthCache::new(std::slice::from_ref(&views))),
        policy: intrinsics_policy(ctx.scene, plan, &caps),
        bootstrap_k: None,
        notes: Vec::new(),
        peak_cache_entries: 0,
    };
    for &j in deps {
        let path = geoff3d_io::chunk_artifact::artifact_path(ctx.chunks_dir, plan.chunks[j].id);
        let a = ChunkArtifact::read(&path)
            .map_err(|e| format!("chunk {j} (a dependency) is not done: {e}"))?;
        if a.meta.run_fingerprint != ctx.fingerprint {
            return Err(format!(
                "chunk {j} (a dependency): {} holds another run's artifact",
                path.display()
            ));
        }
        let r: ChunkRecord = serde_json::from_value(a.meta.extra.clone())
            .map_err(|e| format!("chunk {j} (a dependency): unreadable record: {e}"))?;
        let update = chunk_update(&state, &a, &r, ctx.settings.confidence_drop);
        apply_update(&mut state, update);
    }
    let size = chunk_working_size(ctx.scene, &views, ctx.settings.max_side);
    let images = read_images(ctx.scene, &views, size, caps.needs_images);
    ctx.predict_chunk(&plan.chunks[k], &views, &state, size, images)
}
