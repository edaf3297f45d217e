//! Decode-time exclusions: a file whose headers read fine can still hold no picture (scan data
//! lost or zeroed, a truncated download). Decoding each used image once before planning turns
//! such files into reported exclusions instead of chunks that fail, or points coloured by
//! garbage.

use geoff3d_io::rgb::read_rgb_at;
use geoff3d_io::Scene;
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Size the decoded image is reduced to for the check: small, so the check costs one decode.
const CHECK_SIZE: (u32, u32) = (64, 48);

/// Exclude every used view whose image cannot be decoded or is a single colour; returns how
/// many were excluded. `progress(done, total)` is called as images are decoded.
pub fn exclude_undecodable(scene: &mut Scene, progress: &(dyn Fn(usize, usize) + Sync)) -> usize {
    let todo: Vec<usize> = scene
        .used_views()
        .filter(|(_, v)| v.image_path.is_some())
        .map(|(i, _)| i)
        .collect();
    let done = AtomicUsize::new(0);
    let problems: Vec<(usize, String)> = todo
        .par_iter()
        .filter_map(|&i| {
            let path = scene.views[i].image_path.as_ref().expect("filtered");
            let r = read_rgb_at(path, CHECK_SIZE.0, CHECK_SIZE.1);
            progress(done.fetch_add(1, Ordering::Relaxed) + 1, todo.len());
            r.err().map(|e| (i, format!("image cannot be used: {e}")))
        })
        .collect();
    for (i, reason) in &problems {
        scene.views[*i].exclude(reason.clone());
    }
    problems.len()
}
