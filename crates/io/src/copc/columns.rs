//! Which columns of nodes each COPC part takes, and the gathering of a part's points from
//! bucketed files ([`super::buckets`]).

use super::buckets::BucketFile;
use super::parts::{CopcFrame, PartPoints};
use crate::error::{IoError, Result};
use std::collections::HashSet;

/// Cuts the columns of the split level into `parts` runs (rows south to north, west to east
/// in a row) of about equal points, counted from the buckets' centres. Every column is in one
/// part; a part may get none.
pub fn plan_columns(
    frame: &CopcFrame,
    split: u32,
    parts: usize,
    sources: &[BucketFile],
) -> Vec<Vec<[u32; 2]>> {
    let n = 1usize << split;
    let size = 2.0 * frame.cube.halfsize / n as f64;
    let mut work = vec![0u64; n * n];
    for file in sources {
        for (centre, count) in file.bucket_counts() {
            let at = |k: usize| {
                let lo = frame.cube.center[k] - frame.cube.halfsize;
                (((centre[k] - lo) / size).floor().max(0.0) as usize).min(n - 1)
            };
            work[at(1) * n + at(0)] += count;
        }
    }
    let parts = parts.max(1);
    // Each column weighs at least one point, so columns without points spread evenly too.
    let total: u64 = work.iter().map(|&w| w.max(1)).sum();
    let mut out = vec![Vec::new(); parts];
    let mut done = 0u64;
    for (i, &w) in work.iter().enumerate() {
        // The part whose share of the total this column's middle falls in.
        let middle = done as f64 + 0.5 * w.max(1) as f64;
        let part = ((middle / total as f64 * parts as f64) as usize).min(parts - 1);
        out[part].push([(i % n) as u32, (i / n) as u32]);
        done += w.max(1);
    }
    out
}

/// A part's points, stored as the frame stores them.
pub struct GatheredPart {
    pub xyz: Vec<[i32; 3]>,
    pub rgb: Option<Vec<[u8; 3]>>,
    pub index: Vec<u32>,
}

impl GatheredPart {
    pub fn points(&self) -> PartPoints<'_> {
        PartPoints {
            xyz: &self.xyz,
            rgb: self.rgb.as_deref(),
            index: Some(&self.index),
        }
    }
}

/// Every point of `columns` (split level `split`) from `sources`, the cloud's bucketed files
/// in order: a point's index in the cloud is its place in its file after the points of the
/// files before.
pub fn gather_columns(
    frame: &CopcFrame,
    split: u32,
    columns: &[[u32; 2]],
    sources: &[BucketFile],
) -> Result<GatheredPart> {
    let wanted: HashSet<[u32; 2]> = columns.iter().copied().collect();
    let boxes: Vec<[[f64; 2]; 2]> = columns
        .iter()
        .map(|&c| frame.column_box(split, c))
        .collect();
    let mut part = GatheredPart {
        xyz: Vec::new(),
        rgb: frame.has_color.then(Vec::new),
        index: Vec::new(),
    };
    let mut first = 0u64;
    for file in sources {
        if file.has_color != frame.has_color {
            return Err(IoError::format(
                file.path(),
                "bucketed points with and without colours in one cloud",
            ));
        }
        for p in file.points_in(&boxes)? {
            let q = frame.quantise(&p.xyz);
            if !wanted.contains(&frame.column(q, split)) {
                continue;
            }
            let index = first + u64::from(p.local);
            part.index.push(u32::try_from(index).map_err(|_| {
                IoError::format(file.path(), "COPC: more than 2^32 points in the cloud")
            })?);
            part.xyz.push(q);
            if let Some(rgb) = part.rgb.as_mut() {
                rgb.push(p.rgb);
            }
        }
        first += file.points;
    }
    Ok(part)
}
