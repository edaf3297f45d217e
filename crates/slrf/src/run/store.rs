//! The chunk store: artifacts on disk in `OUT/chunks/`, read back view by view (a merge step
//! needs a few shared views of a chunk, fusion its core views), and each view's confidence
//! threshold found once per run.

use super::infer::ChunkRecord;
use crate::align::ViewSource;
use geoff3d_core::depth_map::confidence_threshold;
use geoff3d_core::{Pinhole, Se3};
use geoff3d_io::chunk_artifact::{artifact_path, ArtifactMeta, ArtifactView, ChunkArtifact};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

pub struct ChunkStore {
    dir: PathBuf,
    /// Confidence thresholds known so far, by chunk, view position and the drop's bits: from
    /// the chunk records (inference found them) or found here for an artifact without them.
    /// The alignment and the fusion mask the same views (a quantile over every pixel each).
    thresholds: Mutex<HashMap<(usize, usize, u64), Option<f32>>>,
}

impl ChunkStore {
    pub fn new(dir: PathBuf) -> Self {
        ChunkStore {
            dir,
            thresholds: Mutex::new(HashMap::new()),
        }
    }

    pub fn path(&self, id: usize) -> PathBuf {
        artifact_path(&self.dir, id)
    }

    /// The views at `positions` (in that order) of chunk `id`'s artifact; the others are not
    /// decoded.
    pub fn views_at(&self, id: usize, positions: &[usize]) -> Result<Vec<ArtifactView>, String> {
        let (meta, views) =
            ChunkArtifact::read_views(&self.path(id), positions).map_err(|e| e.to_string())?;
        self.remember_recorded_thresholds(id, &meta);
        Ok(views)
    }

    /// The views' cameras (camera-to-world pose, intrinsics) of chunk `id`, from the
    /// artifact's camera tensors alone.
    pub fn cameras(&self, id: usize) -> Result<Vec<(Se3, Pinhole)>, String> {
        ChunkArtifact::read_cameras(&self.path(id)).map_err(|e| e.to_string())
    }

    fn remember_recorded_thresholds(&self, id: usize, meta: &ArtifactMeta) {
        let Ok(record) = serde_json::from_value::<ChunkRecord>(meta.extra.clone()) else {
            return;
        };
        let Some(recorded) = record.confidence_thresholds else {
            return;
        };
        let mut known = self.thresholds.lock().expect("threshold lock");
        for (pos, &t) in recorded.per_view.iter().enumerate() {
            known.insert((id, pos, recorded.drop.to_bits()), t);
        }
    }
}

impl ViewSource for ChunkStore {
    fn view(&self, chunk: usize, pos: usize) -> Result<Arc<ArtifactView>, String> {
        let mut views = self.views_at(chunk, &[pos])?;
        Ok(Arc::new(views.pop().expect("one view asked, one decoded")))
    }

    /// Found once per view and drop (artifacts are only ever replaced by a new run, which
    /// makes a new store).
    fn confidence_threshold(
        &self,
        chunk: usize,
        pos: usize,
        view: &ArtifactView,
        drop: f64,
    ) -> Option<f32> {
        let key = (chunk, pos, drop.to_bits());
        if let Some(&t) = self.thresholds.lock().expect("threshold lock").get(&key) {
            return t;
        }
        let t = confidence_threshold(&view.depth, &view.confidence, drop);
        self.thresholds
            .lock()
            .expect("threshold lock")
            .insert(key, t);
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::align::estimate::{Estimate, Estimator};
    use crate::run::infer::RecordedThresholds;
    use geoff3d_core::Sim3;

    #[test]
    fn recorded_thresholds_serve_their_drop_only() {
        let dir = tempfile::tempdir().unwrap();
        let mut a = ChunkArtifact::example();
        // A recorded value no view's maps give, so that its use shows.
        let record = ChunkRecord {
            leaf: Estimate {
                estimator: Estimator::None,
                transform: Sim3::identity(),
                valid: true,
                n_correspondences: 0,
            },
            median_gsd: None,
            depth_priors: 0,
            intrinsics_prior: false,
            core_view_bounds: None,
            confidence_thresholds: Some(RecordedThresholds {
                drop: 0.25,
                per_view: vec![Some(0.123), None],
            }),
            predict_seconds: 0.0,
            attempts: 1,
        };
        a.meta.extra = serde_json::to_value(&record).unwrap();
        a.write(&artifact_path(dir.path(), 7)).unwrap();
        let store = ChunkStore::new(dir.path().to_path_buf());
        let v0 = store.view(7, 0).unwrap();
        assert_eq!(*v0, a.views[0]);
        assert_eq!(store.confidence_threshold(7, 0, &v0, 0.25), Some(0.123));
        let v1 = store.view(7, 1).unwrap();
        assert_eq!(store.confidence_threshold(7, 1, &v1, 0.25), None);
        // Another drop: found from the maps.
        let own = confidence_threshold(&v0.depth, &v0.confidence, 0.5);
        assert!(own.is_some() && own != Some(0.123));
        assert_eq!(store.confidence_threshold(7, 0, &v0, 0.5), own);
        // An artifact without the record's thresholds: found from the maps.
        let plain = ChunkArtifact::example();
        plain.write(&artifact_path(dir.path(), 8)).unwrap();
        let p0 = store.view(8, 0).unwrap();
        assert_eq!(
            store.confidence_threshold(8, 0, &p0, 0.25),
            confidence_threshold(&p0.depth, &p0.confidence, 0.25)
        );
        assert!(store.view(8, 5).unwrap_err().contains("no view 5"));
    }
}
