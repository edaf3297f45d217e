//! The chunk store: artifacts on disk in `OUT/chunks/`, read back with a small cache so the
//! alignment and fusion passes do not decode a chunk once per view.

use crate::align::ViewSource;
use geoff3d_core::depth_map::confidence_threshold;
use geoff3d_core::{Pinhole, Se3};
use geoff3d_io::chunk_artifact::{artifact_path, ArtifactView, ChunkArtifact};
use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

/// The decoded views of one chunk, shared between passes.
pub type ChunkViews = Arc<Vec<Arc<ArtifactView>>>;

pub struct ChunkStore {
    dir: PathBuf,
    capacity: usize,
    cache: Mutex<VecDeque<(usize, ChunkViews)>>,
    /// Confidence thresholds found so far, by chunk, view position and the drop's bits: the
    /// alignment and the fusion mask the same views (a quantile over every pixel each time).
    thresholds: Mutex<HashMap<(usize, usize, u64), Option<f32>>>,
}

impl ChunkStore {
    pub fn new(dir: PathBuf, capacity: usize) -> Self {
        ChunkStore {
            dir,
            capacity: capacity.max(1),
            cache: Mutex::new(VecDeque::new()),
            thresholds: Mutex::new(HashMap::new()),
        }
    }

    pub fn path(&self, id: usize) -> PathBuf {
        artifact_path(&self.dir, id)
    }

    /// The views of chunk `id`'s artifact.
    pub fn views(&self, id: usize) -> Result<ChunkViews, String> {
        if let Some(v) = self.cached(id) {
            return Ok(v);
        }
        let art = ChunkArtifact::read(&self.path(id)).map_err(|e| e.to_string())?;
        let views: ChunkViews = Arc::new(art.views.into_iter().map(Arc::new).collect());
        let mut cache = self.cache.lock().expect("chunk cache lock");
        cache.push_back((id, views.clone()));
        while cache.len() > self.capacity {
            cache.pop_front();
        }
        Ok(views)
    }

    /// The views' cameras (camera-to-world pose, intrinsics) of chunk `id`: from the cache
    /// when it holds the chunk, else from the artifact's camera tensors alone.
    pub fn cameras(&self, id: usize) -> Result<Vec<(Se3, Pinhole)>, String> {
        if let Some(v) = self.cached(id) {
            return Ok(v.iter().map(|v| (v.c2w, v.intrinsics)).collect());
        }
        ChunkArtifact::read_cameras(&self.path(id)).map_err(|e| e.to_string())
    }

    fn cached(&self, id: usize) -> Option<ChunkViews> {
        let cache = self.cache.lock().expect("chunk cache lock");
        cache.iter().find(|(c, _)| *c == id).map(|(_, v)| v.clone())
    }
}

impl ViewSource for ChunkStore {
    fn view(&self, chunk: usize, pos: usize) -> Result<Arc<ArtifactView>, String> {
        let views = self.views(chunk)?;
        views
            .get(pos)
            .cloned()
            .ok_or_else(|| format!("chunk {chunk} has no view {pos}"))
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
