//! The fused cloud of a run as its outputs read it: held in memory (fused in this process),
//! or the fusion bands' clouds on disk, of which the outputs put together from the bands'
//! files need only the points at some indices (the COLMAP subsample, the DSM's ground
//! height, the points a `--max-points` cap keeps). The whole cloud is read from the bands only
//! when an output must be written from it (a band's part lost), and then once.

use crate::error::SlrfError;
use crate::maps::FusedPoints;
use geoff3d_io::ply::{read_ply, read_ply_at, PointCloud};
use rayon::prelude::*;
use std::path::PathBuf;
use std::sync::{Mutex, OnceLock};

pub struct RunCloud {
    source: Source,
    whole: OnceLock<PointCloud>,
    /// Held while the bands are read, so that outputs written side by side read them once.
    loading: Mutex<()>,
}

enum Source {
    Memory(PointCloud),
    /// The bands' clouds in order, with their points.
    Bands(Vec<(PathBuf, usize)>),
}

impl RunCloud {
    pub fn in_memory(cloud: PointCloud) -> RunCloud {
        RunCloud {
            source: Source::Memory(cloud),
            whole: OnceLock::new(),
            loading: Mutex::new(()),
        }
    }

    pub fn of_bands(bands: Vec<(PathBuf, usize)>) -> RunCloud {
        RunCloud {
            source: Source::Bands(bands),
            whole: OnceLock::new(),
            loading: Mutex::new(()),
        }
    }

    pub fn len(&self) -> usize {
        match &self.source {
            Source::Memory(c) => c.len(),
            Source::Bands(b) => b.iter().map(|(_, n)| n).sum(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The whole cloud: read from the bands (side by side) the first time it is needed.
    pub fn whole(&self) -> Result<&PointCloud, SlrfError> {
        let bands = match &self.source {
            Source::Memory(c) => return Ok(c),
            Source::Bands(b) => b,
        };
        let _loading = self.loading.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(c) = self.whole.get() {
            return Ok(c);
        }
        let clouds = bands
            .par_iter()
            .map(|(path, n)| {
                let cloud = read_ply(path)?;
                if cloud.len() != *n {
                    return Err(miscounted(path, cloud.len(), *n));
                }
                Ok(cloud)
            })
            .collect::<Result<Vec<_>, SlrfError>>()?;
        Ok(self
            .whole
            .get_or_init(|| crate::fuse::tiles::concat(clouds)))
    }

    /// The points at `keep` (ascending indices) with their attributes.
    pub fn at(&self, keep: &[usize]) -> Result<PointCloud, SlrfError> {
        let bands = match (&self.source, self.whole.get()) {
            (Source::Memory(c), _) | (_, Some(c)) => return Ok(c.subset(keep)),
            (Source::Bands(b), None) => b,
        };
        let mut parts = Vec::with_capacity(bands.len());
        let (mut first, mut k) = (0usize, 0usize);
        for (path, n) in bands {
            let end = first + n;
            let start = k;
            while k < keep.len() && keep[k] < end {
                k += 1;
            }
            let local: Vec<usize> = keep[start..k].iter().map(|i| i - first).collect();
            let part = read_ply_at(path, &local)?;
            parts.push(part);
            first = end;
        }
        if k < keep.len() {
            return Err(SlrfError::Run(format!(
                "point {} asked for, the bands hold {first}",
                keep[k]
            )));
        }
        Ok(crate::fuse::tiles::concat(parts))
    }
}

fn miscounted(path: &std::path::Path, found: usize, recorded: usize) -> SlrfError {
    SlrfError::Run(format!(
        "{}: {found} points, its record says {recorded}; fuse the band again (`geoff3d run fuse`)",
        path.display()
    ))
}

impl FusedPoints for RunCloud {
    fn len(&self) -> usize {
        RunCloud::len(self)
    }
    fn points_at(&self, keep: &[usize]) -> Result<Vec<[f64; 3]>, SlrfError> {
        Ok(self.at(keep)?.points)
    }
    fn all_points(&self) -> Result<&[[f64; 3]], SlrfError> {
        Ok(&self.whole()?.points)
    }
}
