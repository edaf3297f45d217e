//! The SLRF chunk plan (SPEC-SLRF §1–§4): footprints, the flight frame, the adaptive tree of
//! core views, seam views, chunk adjacency and the centre-out processing order; or the temporal
//! partition of the ablation baseline.

pub mod flight_frame;
pub mod footprint;
pub mod grid;
pub mod order;
pub mod plot;
pub mod sanity;
pub mod seams;
pub mod temporal;
pub mod tree;

use crate::error::SlrfError;
use flight_frame::{estimate_flight_frame, FlightFrame};
use footprint::{
    depth_footprint, heading_free_nadir_footprint, intrinsics_or_fallback, prior_plane_footprint,
    Footprint, FootprintMode, FootprintSettings,
};
use geoff3d_core::stats::median;
use geoff3d_core::{Geodetic, Vec3};
use geoff3d_io::scene::Frame;
use geoff3d_io::Scene;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicUsize, Ordering};

/// How chunks are formed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Pipeline {
    /// Footprint tree, seams, centre-out order (the paper's SLRF).
    #[default]
    Hierarchical,
    /// Overlapping windows in acquisition order (ablation baseline).
    Temporal,
}

/// Settings of the planner; every constant of SPEC-SLRF §1–§4.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanSettings {
    /// M: most views per chunk.
    pub max_views: usize,
    pub min_chunk_size: usize,
    pub pipeline: Pipeline,
    pub footprints: FootprintSettings,
    /// Ground height (scene frame) for prior-plane footprints; `None` = from the scene.
    pub ground_height: Option<f64>,
    /// Leaves whose regions are at most this far apart are neighbours (m).
    pub neighbor_margin: f64,
    /// Overlap of temporal windows as a fraction of M.
    pub temporal_overlap: f64,
    /// Plan even when a sanity check fails (mixed surveys, implausible ground): the message
    /// becomes a warning of the plan.
    #[serde(default)]
    pub force: bool,
}

impl Default for PlanSettings {
    fn default() -> Self {
        Self {
            max_views: 30,
            min_chunk_size: 8,
            pipeline: Pipeline::Hierarchical,
            footprints: FootprintSettings::default(),
            ground_height: None,
            neighbor_margin: 0.0,
            temporal_overlap: 0.25,
            force: false,
        }
    }
}

/// `target_core = max(1, min(M − 1, ⌊0.7·M⌋))`.
pub fn target_core(max_views: usize) -> usize {
    ((7 * max_views) / 10)
        .min(max_views.saturating_sub(1))
        .max(1)
}

/// Where the ground height came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GroundSource {
    /// `--ground-height`.
    User,
    /// Camera altitude − relative altitude (DJI XMP, senseFly, priors.csv `rel_alt`).
    RelativeAltitude,
    /// `ground_height` in scene.json.
    SceneJson,
    /// Median height of the scene's depth maps.
    DepthMaps,
    /// Nothing known: 0 in the scene frame.
    Default,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundHeight {
    pub value: f64,
    pub source: GroundSource,
}

/// One view of the scene as planned.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanView {
    pub name: String,
    pub used: bool,
    pub reason: Option<String>,
    /// Camera centre prior (scene frame).
    pub center: Option<[f64; 3]>,
    /// Ground footprint `[xmin, ymin, xmax, ymax]` in the scene frame.
    pub footprint: Option<[f64; 4]>,
    /// Index of the view in the scene.
    pub scene_index: usize,
}

/// One chunk: core views (this chunk's own) and seam views (borrowed from neighbours).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanChunk {
    /// Position in processing order.
    pub id: usize,
    /// Leaf key: path of 0/1 bits from the tree root (`t<N>` for temporal windows).
    pub key: String,
    pub order: usize,
    pub core: Vec<String>,
    pub seam: Vec<String>,
    /// Ids of adjacent chunks, ascending.
    pub neighbors: Vec<usize>,
    /// Scene indices of the core and seam views (acquisition order).
    pub core_views: Vec<usize>,
    pub seam_views: Vec<usize>,
    /// Leaf region in the flight frame `[xmin, ymin, xmax, ymax]` (hierarchical only).
    pub region: Option<[f64; 4]>,
    /// Mean of the core camera centres.
    pub centre: [f64; 3],
}

impl PlanChunk {
    /// Core and seam views in the stable order they are fed to the predictor.
    pub fn all_views(&self) -> Vec<usize> {
        let mut v: Vec<usize> = self
            .core_views
            .iter()
            .chain(&self.seam_views)
            .copied()
            .collect();
        v.sort_unstable();
        v
    }
}

/// The plan of a scene (`plan.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    pub generator: String,
    pub max_views: usize,
    pub target_core: usize,
    pub min_chunk_size: usize,
    pub pipeline: Pipeline,
    pub footprint_mode: FootprintMode,
    pub ground_height: GroundHeight,
    pub frame: Frame,
    pub origin: Option<Geodetic>,
    pub flight_frame: FlightFrame,
    pub views: Vec<PlanView>,
    pub chunks: Vec<PlanChunk>,
    /// Assumptions made (fallback field of view, unknown headings, …).
    pub notes: Vec<String>,
    /// The scene's warnings (altitudes) and the sanity checks that failed but were overridden
    /// (`force`): printed loudly.
    #[serde(default)]
    pub warnings: Vec<String>,
}

impl Plan {
    pub fn n_used(&self) -> usize {
        self.views.iter().filter(|v| v.used).count()
    }
}

/// A chunk before ordering: positions into the list of used views.
struct RawChunk {
    key: String,
    region: Option<[f64; 4]>,
    core: Vec<usize>,
    seam: Vec<usize>,
}

/// The footprint note of a camera that finds no ground below it.
const NOT_ABOVE_GROUND: &str = "camera is not above the ground plane";

/// Ground height for prior-plane footprints, in the order of SPEC-SLRF §1.
pub fn ground_height(scene: &Scene, user: Option<f64>) -> GroundHeight {
    if let Some(g) = user {
        return GroundHeight {
            value: g,
            source: GroundSource::User,
        };
    }
    let rel: Vec<f64> = scene
        .used_views()
        .filter_map(|(_, v)| Some(v.translation_prior?.z - v.height_above_ground?))
        .collect();
    if let Some(g) = median(&rel) {
        return GroundHeight {
            value: g,
            source: GroundSource::RelativeAltitude,
        };
    }
    if let Some(g) = scene.meta.ground_height.filter(|g| g.is_finite()) {
        return GroundHeight {
            value: g,
            source: GroundSource::SceneJson,
        };
    }
    // Depth maps: median height of a sparse sample of a few views (cheap, and enough for a
    // plane that only shapes the footprints).
    let with_depth: Vec<&geoff3d_io::View> = scene
        .used_views()
        .map(|(_, v)| v)
        .filter(|v| v.depth_path.is_some() && v.rotation_prior.is_some())
        .collect();
    if !with_depth.is_empty() {
        let step = (with_depth.len() / 16).max(1);
        let zs: Vec<f64> = with_depth
            .iter()
            .step_by(step)
            .filter_map(|v| {
                let points = footprint::depth_world_points(v, 16, 60.0).ok()?;
                median(&points.iter().map(|p| p.z).collect::<Vec<f64>>())
            })
            .collect();
        if let Some(g) = median(&zs) {
            return GroundHeight {
                value: g,
                source: GroundSource::DepthMaps,
            };
        }
    }
    GroundHeight {
        value: 0.0,
        source: GroundSource::Default,
    }
}

/// Plan a scene. `progress(done, total)` is called while footprints are computed.
pub fn plan_scene(
    scene: &Scene,
    settings: &PlanSettings,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Plan, SlrfError> {
    if settings.max_views < 2 {
        return Err(SlrfError::Setting(format!(
            "max_views must be at least 2 (got {})",
            settings.max_views
        )));
    }
    let used: Vec<usize> = scene.used_views().map(|(i, _)| i).collect();
    if used.len() < 2 {
        return Err(SlrfError::TooFewViews(used.len()));
    }
    let centres: Vec<Vec3> = used
        .iter()
        .map(|&i| {
            scene.views[i]
                .translation_prior
                .expect("used views have priors")
        })
        .collect();
    let spread = centres
        .iter()
        .map(|c| (c - centres[0]).norm())
        .fold(0.0, f64::max);
    if !(spread > 1e-6) {
        return Err(SlrfError::AllViewsAtOnePoint(used.len()));
    }
    let mut notes = Vec::new();
    // The scene's own warnings (altitude drift, outliers) travel with the plan.
    let mut warnings = scene.warnings.clone();
    let mut refuse_or_warn = |msg: Option<String>| -> Result<(), SlrfError> {
        match msg {
            Some(m) if !settings.force => Err(SlrfError::Implausible(m)),
            Some(m) => {
                warnings.push(format!("{m} (planned anyway: --force-plan)"));
                Ok(())
            }
            None => Ok(()),
        }
    };
    let used_names: Vec<String> = used.iter().map(|&i| scene.views[i].name.clone()).collect();
    refuse_or_warn(sanity::check_single_survey(&centres, &used_names))?;
    let ground = ground_height(scene, settings.ground_height);
    notes.push(format!(
        "ground height {:.3} m (source: {:?})",
        ground.value, ground.source
    ));

    // Footprints.
    let fs = &settings.footprints;
    let done = AtomicUsize::new(0);
    let results: Vec<(Footprint, Option<String>)> = used
        .par_iter()
        .zip(centres.par_iter())
        .map(|(&i, c)| {
            let v = &scene.views[i];
            let (k, _) = intrinsics_or_fallback(v, fs.fallback_hfov_deg);
            let plane = || -> (Footprint, Option<String>) {
                match v.rotation_prior {
                    Some(r) => match prior_plane_footprint(c, &r, &k, ground.value, fs) {
                        Some(f) => (f, None),
                        None => (
                            Footprint::point(c.x, c.y),
                            Some(NOT_ABOVE_GROUND.to_string()),
                        ),
                    },
                    None => match heading_free_nadir_footprint(c, &k, ground.value) {
                        Some(f) => (
                            f,
                            Some(
                                "no rotation prior: assumed a nadir camera of unknown heading"
                                    .into(),
                            ),
                        ),
                        None => (
                            Footprint::point(c.x, c.y),
                            Some(NOT_ABOVE_GROUND.to_string()),
                        ),
                    },
                }
            };
            let out = match fs.mode {
                FootprintMode::PriorPlane => plane(),
                FootprintMode::Depth => match depth_footprint(v, fs) {
                    Ok(f) => (f, None),
                    Err(why) => {
                        let (f, note) = plane();
                        let why = format!("depth footprint unavailable ({why}); prior-plane used");
                        (f, Some(note.map_or(why.clone(), |n| format!("{why}; {n}"))))
                    }
                },
            };
            progress(done.fetch_add(1, Ordering::Relaxed) + 1, used.len());
            out
        })
        .collect();
    let n_fallback_k = used
        .iter()
        .filter(|&&i| scene.views[i].intrinsics.is_none())
        .count();
    if n_fallback_k > 0 {
        notes.push(format!(
            "{n_fallback_k} views without intrinsics: assumed a {}° horizontal field of view",
            fs.fallback_hfov_deg
        ));
    }
    let not_above = results
        .iter()
        .filter(|(_, n)| n.as_deref().is_some_and(|n| n.contains(NOT_ABOVE_GROUND)))
        .count();
    let above_ground: Vec<Option<f64>> = used
        .iter()
        .map(|&i| scene.views[i].height_above_ground)
        .collect();
    // Depth footprints do not use the plane unless they fall back to it.
    let plane_used = fs.mode == FootprintMode::PriorPlane || not_above > 0;
    refuse_or_warn(
        plane_used
            .then(|| {
                sanity::check_ground(
                    &ground,
                    &sanity::GroundEvidence {
                        centres: &centres,
                        above_ground: &above_ground,
                        not_above,
                    },
                )
            })
            .flatten(),
    )?;
    let mut note_counts: std::collections::BTreeMap<&str, usize> = Default::default();
    for (_, n) in &results {
        if let Some(n) = n {
            *note_counts.entry(n.as_str()).or_default() += 1;
        }
    }
    for (n, count) in note_counts {
        notes.push(format!("{count} views: {n}"));
    }
    let footprints: Vec<Footprint> = results.into_iter().map(|(f, _)| f).collect();

    // Flight frame.
    let xy: Vec<[f64; 2]> = centres.iter().map(|c| [c.x, c.y]).collect();
    let ff = estimate_flight_frame(&xy);
    let local_centres: Vec<[f64; 2]> = footprints.iter().map(|f| ff.to_local(f.centre)).collect();
    let local_boxes: Vec<[f64; 4]> = footprints.iter().map(|f| ff.box_to_local(f.bbox)).collect();
    let names: Vec<String> = used.iter().map(|&i| scene.views[i].name.clone()).collect();

    // Chunks over positions in `used`, before ordering.
    let mut raw: Vec<RawChunk> = Vec::new();
    match settings.pipeline {
        Pipeline::Hierarchical => {
            let mut root = [
                f64::INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
            ];
            for (b, c) in local_boxes.iter().zip(&local_centres) {
                root[0] = root[0].min(b[0]).min(c[0]);
                root[1] = root[1].min(b[1]).min(c[1]);
                root[2] = root[2].max(b[2]).max(c[0]);
                root[3] = root[3].max(b[3]).max(c[1]);
            }
            let pad = root.iter().fold(1.0f64, |m, v| m.max(v.abs())) * 1e-6;
            for a in 0..2 {
                if root[a + 2] - root[a] <= 1e-9 {
                    root[a] -= pad;
                    root[a + 2] += pad;
                }
            }
            let limits = tree::TreeLimits {
                target_core: target_core(settings.max_views),
                min_chunk_size: settings.min_chunk_size,
                max_views: settings.max_views,
            };
            let leaves = tree::build_tree(&local_centres, root, limits);
            let nbrs = seams::leaf_neighbours(&leaves, settings.neighbor_margin);
            let seam_lists =
                seams::seam_views(&leaves, &nbrs, &local_boxes, &names, settings.max_views);
            for (leaf, seam) in leaves.into_iter().zip(seam_lists) {
                raw.push(RawChunk {
                    key: leaf.key,
                    region: Some(leaf.region),
                    core: leaf.members,
                    seam,
                });
            }
        }
        Pipeline::Temporal => {
            for (w, win) in temporal::temporal_windows(
                used.len(),
                settings.max_views,
                settings.temporal_overlap,
            )
            .into_iter()
            .enumerate()
            {
                raw.push(RawChunk {
                    key: format!("t{w}"),
                    region: None,
                    core: win.core,
                    seam: win.seam,
                });
            }
        }
    }

    // Order.
    let chunk_centres: Vec<Vec3> = raw
        .iter()
        .map(|r| r.core.iter().map(|&p| centres[p]).sum::<Vec3>() / r.core.len() as f64)
        .collect();
    let chunk_views: Vec<Vec<usize>> = raw
        .iter()
        .map(|r| r.core.iter().chain(&r.seam).copied().collect())
        .collect();
    let keys: Vec<String> = raw.iter().map(|r| r.key.clone()).collect();
    let adjacency = order::chunk_adjacency(&chunk_views, &keys, &chunk_centres);
    let processing: Vec<usize> = match settings.pipeline {
        Pipeline::Hierarchical => {
            let mean = centres.iter().sum::<Vec3>() / centres.len() as f64;
            order::centre_out_order(&adjacency, &chunk_centres, &mean)
        }
        // The temporal chain runs in acquisition order.
        Pipeline::Temporal => (0..raw.len()).collect(),
    };
    let mut id_of = vec![0usize; raw.len()];
    for (id, &c) in processing.iter().enumerate() {
        id_of[c] = id;
    }
    let chunks: Vec<PlanChunk> = processing
        .iter()
        .enumerate()
        .map(|(id, &c)| {
            let RawChunk {
                key,
                region,
                core,
                seam,
            } = &raw[c];
            let mut neighbors: Vec<usize> = adjacency[c].iter().map(|&n| id_of[n]).collect();
            neighbors.sort_unstable();
            let ctr = chunk_centres[c];
            PlanChunk {
                id,
                key: key.clone(),
                order: id,
                core: core.iter().map(|&p| names[p].clone()).collect(),
                seam: seam.iter().map(|&p| names[p].clone()).collect(),
                neighbors,
                core_views: core.iter().map(|&p| used[p]).collect(),
                seam_views: seam.iter().map(|&p| used[p]).collect(),
                region: *region,
                centre: [ctr.x, ctr.y, ctr.z],
            }
        })
        .collect();

    // Views, all of them, with their reasons.
    let mut pos_of = vec![usize::MAX; scene.views.len()];
    for (p, &i) in used.iter().enumerate() {
        pos_of[i] = p;
    }
    let views = scene
        .views
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let p = pos_of[i];
            PlanView {
                name: v.name.clone(),
                used: p != usize::MAX,
                reason: v.excluded.clone(),
                center: v.translation_prior.map(|c| [c.x, c.y, c.z]),
                footprint: (p != usize::MAX).then(|| footprints[p].bbox),
                scene_index: i,
            }
        })
        .collect();

    Ok(Plan {
        generator: format!("geoff3d {}", env!("CARGO_PKG_VERSION")),
        max_views: settings.max_views,
        target_core: target_core(settings.max_views),
        min_chunk_size: settings.min_chunk_size,
        pipeline: settings.pipeline,
        footprint_mode: fs.mode,
        ground_height: ground,
        frame: scene.frame,
        origin: scene.frame.origin(),
        flight_frame: ff,
        views,
        chunks,
        notes,
        warnings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_core_formula() {
        assert_eq!(target_core(30), 21);
        assert_eq!(target_core(20), 14);
        assert_eq!(target_core(40), 28);
        assert_eq!(target_core(2), 1);
        assert_eq!(target_core(3), 2);
    }
}
