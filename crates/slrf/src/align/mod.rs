//! Alignment of the chunks (SPEC-SLRF §6): each chunk anchored to the priors (leaf), chunks
//! merged along the tree or the temporal chain from their shared views (post-alignment), then
//! one global alignment of all cameras to the priors.

pub mod correspondences;
pub mod estimate;
pub mod hierarchy;

use correspondences::{pixel_correspondences, CorrespondenceSettings, SharedView};
use estimate::{estimate, Estimate, Estimator};
use geoff3d_core::rng::{rng_for, Stage};
use geoff3d_core::{Sim3, Vec3};
use geoff3d_io::chunk_artifact::ArtifactView;
use hierarchy::MergeStep;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::Arc;

/// A view of a chunk, as the merge step sees it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChunkViewRef {
    pub scene_index: usize,
    pub is_core: bool,
}

/// Source of the per-view predictions (the chunk store on disk, or memory in tests); read
/// from several threads at once.
pub trait ViewSource: Sync {
    /// Prediction of the `pos`-th view of chunk `chunk`.
    fn view(&self, chunk: usize, pos: usize) -> Result<Arc<ArtifactView>, String>;

    /// The confidence threshold of that view (`view`) at `drop`
    /// ([`geoff3d_core::depth_map::confidence_threshold`]); a source may keep it for the
    /// next pass that asks.
    fn confidence_threshold(
        &self,
        _chunk: usize,
        _pos: usize,
        view: &ArtifactView,
        drop: f64,
    ) -> Option<f32> {
        geoff3d_core::depth_map::confidence_threshold(&view.depth, &view.confidence, drop)
    }
}

/// A fetched view and its confidence threshold.
type Fetched = (Arc<ArtifactView>, Option<f32>);

/// What one merge step did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EdgeRecord {
    pub node: String,
    pub anchor: Vec<usize>,
    pub moved: Vec<usize>,
    pub shared_views: usize,
    pub estimate: Estimate,
    /// Why the edge was not applied, when it was not.
    pub skipped: Option<String>,
}

/// For each scene view in a set of chunks: the chunk and position to take its prediction
/// from: a chunk where it is core if there is one, else the lowest chunk id.
fn representative(
    members: &[usize],
    chunk_views: &[Vec<ChunkViewRef>],
) -> std::collections::BTreeMap<usize, (usize, usize)> {
    let mut best: std::collections::BTreeMap<usize, (usize, usize, bool)> = Default::default();
    for &c in members {
        for (pos, v) in chunk_views[c].iter().enumerate() {
            let e = best.entry(v.scene_index).or_insert((c, pos, v.is_core));
            let better = (v.is_core && !e.2) || (v.is_core == e.2 && c < e.0);
            if better {
                *e = (c, pos, v.is_core);
            }
        }
    }
    best.into_iter().map(|(k, (c, p, _))| (k, (c, p))).collect()
}

/// How the merge steps estimate their transforms.
#[derive(Clone, Debug, PartialEq)]
pub struct PostAlignSettings {
    pub estimator: Estimator,
    pub correspondences: CorrespondenceSettings,
    pub seed: u64,
}

/// Apply the merge steps: each moved subtree is aligned onto its anchor from the shared views'
/// pixel correspondences and the edge transform is composed into every moved chunk
/// (`T ← T_edge ∘ T`). Failed chunks (`usable[c] == false`) take no part.
pub fn post_align(
    steps: &[MergeStep],
    chunk_views: &[Vec<ChunkViewRef>],
    usable: &[bool],
    source: &dyn ViewSource,
    transforms: &mut [Sim3],
    settings: &PostAlignSettings,
) -> Result<Vec<EdgeRecord>, String> {
    let (estimator, corr, seed) = (settings.estimator, &settings.correspondences, settings.seed);
    let mut records = Vec::new();
    for (k, step) in steps.iter().enumerate() {
        let anchor: Vec<usize> = step.anchor.iter().copied().filter(|&c| usable[c]).collect();
        let moved: Vec<usize> = step.moved.iter().copied().filter(|&c| usable[c]).collect();
        let mut record = EdgeRecord {
            node: step.node.clone(),
            anchor: anchor.clone(),
            moved: moved.clone(),
            shared_views: 0,
            estimate: estimate(
                Estimator::None,
                &[],
                &[],
                &mut rng_for(seed, Stage::EdgeAlign, 0),
            ),
            skipped: None,
        };
        if anchor.is_empty() || moved.is_empty() || estimator == Estimator::None {
            record.skipped = Some(if estimator == Estimator::None {
                "post-alignment is off".into()
            } else {
                "one side has no usable chunk".into()
            });
            records.push(record);
            continue;
        }
        let a = representative(&anchor, chunk_views);
        let m = representative(&moved, chunk_views);
        let pairs: Vec<((usize, usize), (usize, usize))> = m
            .iter()
            .filter_map(|(view, &moved)| Some((moved, *a.get(view)?)))
            .collect();
        // Read chunk by chunk, chunks in parallel (each chunk's artifact decoded once per
        // step, whatever the store's cache holds), then use the views in the pairs' order.
        let mut wanted: Vec<(usize, usize)> = pairs.iter().flat_map(|&(m, a)| [m, a]).collect();
        wanted.sort_unstable();
        wanted.dedup();
        let by_chunk: Vec<&[(usize, usize)]> = wanted.chunk_by(|x, y| x.0 == y.0).collect();
        let confidence_drop = corr.confidence_drop;
        let fetched: Vec<Vec<((usize, usize), Fetched)>> = by_chunk
            .par_iter()
            .map(|refs| {
                refs.iter()
                    .map(|&(c, p)| {
                        let v = source.view(c, p)?;
                        let t = source.confidence_threshold(c, p, &v, confidence_drop);
                        Ok(((c, p), (v, t)))
                    })
                    .collect::<Result<Vec<_>, String>>()
            })
            .collect::<Result<_, _>>()?;
        let views: HashMap<(usize, usize), Fetched> = fetched.into_iter().flatten().collect();
        let loaded: Vec<_> = pairs
            .iter()
            .map(|&((mc, mp), (ac, ap))| {
                (mc, views[&(mc, mp)].clone(), ac, views[&(ac, ap)].clone())
            })
            .collect();
        drop(views);
        record.shared_views = loaded.len();
        let shared: Vec<SharedView> = loaded
            .iter()
            .map(|(mc, (mv, mt), ac, (av, at))| SharedView {
                src: mv,
                src_transform: &transforms[*mc],
                src_threshold: *mt,
                dst: av,
                dst_transform: &transforms[*ac],
                dst_threshold: *at,
            })
            .collect();
        let mut rng = rng_for(seed, Stage::EdgeAlign, k as u64);
        let (src, dst) = pixel_correspondences(&shared, corr, &mut rng);
        drop(shared);
        let est = estimate(estimator, &src, &dst, &mut rng);
        record.estimate = est;
        if src.len() < corr.min_total {
            record.estimate.valid = false;
            record.skipped = Some(format!(
                "{} correspondences from {} shared views (at least {} needed)",
                src.len(),
                record.shared_views,
                corr.min_total
            ));
        } else if !est.valid || !est.transform.is_finite() {
            record.skipped = Some("the estimate is degenerate".into());
        } else {
            for &c in &moved {
                transforms[c] = est.transform.compose(&transforms[c]);
            }
        }
        records.push(record);
    }
    Ok(records)
}

/// Leaf anchoring: predicted camera centres of a chunk onto their priors.
pub fn leaf_align(
    predicted: &[Vec3],
    priors: &[Vec3],
    estimator: Estimator,
    seed: u64,
    chunk_id: usize,
) -> Estimate {
    let mut rng = rng_for(seed, Stage::LeafAlign, chunk_id as u64);
    estimate(estimator, predicted, priors, &mut rng)
}

/// Final global alignment: one camera centre per view onto the priors.
pub fn global_align(
    predicted: &[Vec3],
    priors: &[Vec3],
    estimator: Estimator,
    seed: u64,
) -> Estimate {
    let mut rng = rng_for(seed, Stage::GlobalAlign, 0);
    estimate(estimator, predicted, priors, &mut rng)
}

#[cfg(test)]
mod tests {
    use super::*;
    use geoff3d_core::predictor::Map2;
    use geoff3d_core::rotation::rot_z;
    use geoff3d_core::{GaSim, Pinhole, Se3};
    use std::collections::HashMap;

    struct Mem(HashMap<(usize, usize), Arc<ArtifactView>>);
    impl ViewSource for Mem {
        fn view(&self, chunk: usize, pos: usize) -> Result<Arc<ArtifactView>, String> {
            self.0
                .get(&(chunk, pos))
                .cloned()
                .ok_or_else(|| "missing".into())
        }
    }

    fn terrain_view(c2w: Se3) -> ArtifactView {
        let (w, h) = (80u32, 60u32);
        let k = Pinhole::new(70.0, 70.0, 40.0, 30.0, w, h);
        // Depth of a bumpy ground seen from above, so the correspondences have XY spread.
        let data = (0..w * h)
            .map(|i| 100.0 - 3.0 * ((i % w) as f32 * 0.2).sin() * ((i / w) as f32 * 0.15).cos())
            .collect();
        ArtifactView {
            c2w,
            intrinsics: k,
            depth: Map2 {
                width: w,
                height: h,
                data,
            },
            confidence: Map2 {
                width: w,
                height: h,
                data: vec![1.0; (w * h) as usize],
            },
            rays: None,
        }
    }

    #[test]
    fn a_moved_chunk_is_brought_back_onto_its_anchor() {
        // Two chunks predicted the same shared view identically; chunk 1 is displaced.
        let nadir = Se3::new(
            geoff3d_core::rotation::rot_x(std::f64::consts::PI),
            Vec3::new(0.0, 0.0, 100.0),
        );
        let v = Arc::new(terrain_view(nadir));
        let mut mem = HashMap::new();
        mem.insert((0, 0), v.clone());
        mem.insert((1, 0), v.clone());
        let views = vec![
            vec![ChunkViewRef {
                scene_index: 5,
                is_core: true,
            }],
            vec![ChunkViewRef {
                scene_index: 5,
                is_core: false,
            }],
        ];
        let offset = GaSim::rigid(0.05, Vec3::new(2.0, -1.0, 0.5)).to_sim3();
        let mut transforms = vec![Sim3::identity(), offset];
        let steps = hierarchy::tree_merge_steps(&["0".into(), "1".into()]);
        let rec = post_align(
            &steps,
            &views,
            &[true, true],
            &Mem(mem),
            &mut transforms,
            &PostAlignSettings {
                estimator: Estimator::GaRigid,
                correspondences: CorrespondenceSettings::default(),
                seed: 9,
            },
        )
        .unwrap();
        assert_eq!(rec.len(), 1);
        assert!(rec[0].estimate.valid, "{:?}", rec[0]);
        assert_eq!(rec[0].shared_views, 1);
        // Chunk 1 is moved (equal sizes: "0" anchors) back to the identity.
        let t = transforms[1];
        assert!(
            (t.t).norm() < 1e-6 && (t.r - rot_z(0.0)).norm() < 1e-6,
            "{t:?}"
        );
    }
}
