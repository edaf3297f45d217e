//! Work that runs beside the predictor: while it predicts one chunk, the next chunk's images
//! are decoded and the previous chunk's artifact is written, so the chunk loop's wall time
//! approaches the predictor's own. Neither changes what is computed: the decoded images and
//! the written bytes are those of the sequential loop.

use geoff3d_core::predictor::RgbImage;
use geoff3d_io::chunk_artifact::ChunkArtifact;
use geoff3d_io::rgb::read_rgb_at;
use geoff3d_io::Scene;
use rayon::prelude::*;
use std::path::PathBuf;
use std::sync::mpsc::{sync_channel, SyncSender};
use std::thread::{Scope, ScopedJoinHandle};
use std::time::Instant;

/// One chunk's images at its working size (`None` for every view when the predictor takes no
/// images), or the first error in view order.
pub type ChunkImages = Result<Vec<Option<RgbImage>>, String>;

/// Checks every view's size and decodes its image (in parallel); the error reported is that of
/// the first failing view, whatever the thread count.
pub fn read_images(
    scene: &Scene,
    views: &[usize],
    (w, h): (u32, u32),
    decode: bool,
) -> ChunkImages {
    let each: Vec<Result<Option<RgbImage>, String>> = views
        .par_iter()
        .map(|&i| {
            let v = &scene.views[i];
            if v.width == 0 || v.height == 0 {
                return Err(format!("view {}: image size unknown", v.name));
            }
            if !decode {
                return Ok(None);
            }
            let path = v
                .image_path
                .as_ref()
                .ok_or_else(|| format!("view {}: no image file", v.name))?;
            read_rgb_at(path, w, h).map(Some).map_err(|e| e.to_string())
        })
        .collect();
    each.into_iter().collect()
}

/// The decode of one chunk's images, started ahead of its turn.
pub struct Prefetch<'scope> {
    chunk: usize,
    handle: ScopedJoinHandle<'scope, ChunkImages>,
}

impl<'scope> Prefetch<'scope> {
    pub fn start<'env: 'scope>(
        scope: &'scope Scope<'scope, 'env>,
        chunk: usize,
        scene: &'env Scene,
        views: Vec<usize>,
        size: (u32, u32),
    ) -> Self {
        let handle = scope.spawn(move || read_images(scene, &views, size, true));
        Self { chunk, handle }
    }

    /// The images of `chunk` if this prefetch is for it, `None` otherwise (then the prefetch
    /// is abandoned: the loop decodes the chunk itself).
    pub fn take(self, chunk: usize) -> Option<ChunkImages> {
        let images = join(self.handle);
        (self.chunk == chunk).then_some(images)
    }
}

/// The outcome of one artifact write.
pub struct Written {
    /// Position of the chunk in the plan.
    pub index: usize,
    pub error: Option<String>,
    pub seconds: f64,
}

type Job = (usize, PathBuf, ChunkArtifact);

/// Writes chunk artifacts on a thread of its own. At most one artifact waits for the disk, so
/// a disk slower than the predictor holds back the loop instead of filling memory.
pub struct ArtifactWriter<'scope> {
    jobs: SyncSender<Job>,
    handle: ScopedJoinHandle<'scope, Vec<Written>>,
}

impl<'scope> ArtifactWriter<'scope> {
    pub fn start<'env>(scope: &'scope Scope<'scope, 'env>) -> Self {
        let (jobs, queue) = sync_channel::<Job>(1);
        let handle = scope.spawn(move || {
            queue
                .into_iter()
                .map(|(index, path, artifact)| {
                    let t0 = Instant::now();
                    let error = artifact
                        .write(&path)
                        .err()
                        .map(|e| format!("cannot write the chunk artifact: {e}"));
                    Written {
                        index,
                        error,
                        seconds: t0.elapsed().as_secs_f64(),
                    }
                })
                .collect()
        });
        Self { jobs, handle }
    }

    pub fn submit(&self, index: usize, path: PathBuf, artifact: ChunkArtifact) {
        // A send fails only when the writer thread has died; `finish` re-raises its panic.
        let _ = self.jobs.send((index, path, artifact));
    }

    /// Waits for every write and returns their outcomes in submission order.
    pub fn finish(self) -> Vec<Written> {
        drop(self.jobs);
        join(self.handle)
    }
}

/// Joins a helper thread, passing its panic on as the loop's own.
fn join<T>(handle: ScopedJoinHandle<'_, T>) -> T {
    handle
        .join()
        .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
}
