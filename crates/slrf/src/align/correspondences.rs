//! Dense correspondences between two chunks from the views both predicted (SPEC-SLRF §6,
//! GA-Rigid): the same image predicted twice gives two point maps on the same pixel grid, so
//! pixel i of one is pixel i of the other. Pixels must pass the confidence mask on both sides;
//! at most a fixed number per view, then balanced on an XY grid so that one dense building
//! block cannot dominate the fit.

use geoff3d_core::depth_map::{confidence_mask_at, CONFIDENCE_DROP};
use geoff3d_core::rng::{choose_sorted, Rng};
use geoff3d_core::{Sim3, Vec3};
use geoff3d_io::chunk_artifact::ArtifactView;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Limits of the correspondence sampling.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CorrespondenceSettings {
    pub max_per_view: usize,
    /// Cells per axis of the balancing grid.
    pub grid: usize,
    pub max_total: usize,
    /// Below this many the edge is invalid.
    pub min_total: usize,
    pub confidence_drop: f64,
}

impl Default for CorrespondenceSettings {
    fn default() -> Self {
        CorrespondenceSettings {
            max_per_view: 4096,
            grid: 16,
            max_total: 50_000,
            min_total: 512,
            confidence_drop: CONFIDENCE_DROP,
        }
    }
}

/// One shared view: its prediction on the side being moved (`src`) and on the anchor (`dst`),
/// each with the transform its chunk currently has.
pub struct SharedView<'a> {
    pub src: &'a ArtifactView,
    pub src_transform: &'a Sim3,
    /// The view's confidence threshold at the settings' drop (`confidence_threshold`).
    pub src_threshold: Option<f32>,
    pub dst: &'a ArtifactView,
    pub dst_transform: &'a Sim3,
    pub dst_threshold: Option<f32>,
}

/// Pixel-to-pixel 3-D pairs `(src, dst)` of the shared views, sampled and balanced.
pub fn pixel_correspondences(
    views: &[SharedView],
    s: &CorrespondenceSettings,
    rng: &mut Rng,
) -> (Vec<Vec3>, Vec<Vec3>) {
    // The pixels confident on both sides, per view, in parallel (no random choice there);
    // the sampling after it takes the views in order.
    let confident: Vec<Option<Vec<usize>>> = views
        .par_iter()
        .map(|sv| {
            if (sv.src.depth.width, sv.src.depth.height)
                != (sv.dst.depth.width, sv.dst.depth.height)
            {
                return None;
            }
            let ms = confidence_mask_at(&sv.src.depth, &sv.src.confidence, sv.src_threshold);
            let md = confidence_mask_at(&sv.dst.depth, &sv.dst.confidence, sv.dst_threshold);
            Some((0..ms.len()).filter(|&i| ms[i] && md[i]).collect())
        })
        .collect();
    let mut src = Vec::new();
    let mut dst = Vec::new();
    for (sv, both) in views.iter().zip(confident) {
        let Some(both) = both else {
            continue;
        };
        let w = sv.src.depth.width as usize;
        for k in choose_sorted(rng, both.len(), s.max_per_view) {
            let i = both[k];
            let (u, v) = ((i % w) as u32, (i / w) as u32);
            let a = point_at(sv.src, u, v);
            let b = point_at(sv.dst, u, v);
            let (a, b) = (sv.src_transform.apply(&a), sv.dst_transform.apply(&b));
            if a.iter().chain(b.iter()).all(|x| x.is_finite()) {
                src.push(a);
                dst.push(b);
            }
        }
    }
    balance(src, dst, s, rng)
}

/// World point of pixel (u, v) of a view in its chunk's frame.
fn point_at(view: &ArtifactView, u: u32, v: u32) -> Vec3 {
    let z = view.depth.get(u, v) as f64;
    let (x, y) = match &view.rays {
        Some(r) => {
            let r = r[v as usize * view.depth.width as usize + u as usize];
            (r[0] as f64, r[1] as f64)
        }
        None => {
            let r = view.intrinsics.pixel_ray(u, v);
            (r.x, r.y)
        }
    };
    view.c2w.apply(&Vec3::new(x * z, y * z, z))
}

/// Keep at most `max(64, ⌈max_total / grid²⌉)` pairs per cell of a grid over the XY bounding
/// box of the midpoints, then at most `max_total` in all.
fn balance(
    src: Vec<Vec3>,
    dst: Vec<Vec3>,
    s: &CorrespondenceSettings,
    rng: &mut Rng,
) -> (Vec<Vec3>, Vec<Vec3>) {
    if src.is_empty() {
        return (src, dst);
    }
    let mid: Vec<Vec3> = src.iter().zip(&dst).map(|(a, b)| 0.5 * (a + b)).collect();
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for m in &mid {
        for k in 0..2 {
            lo[k] = lo[k].min(m[k]);
            hi[k] = hi[k].max(m[k]);
        }
    }
    let g = s.grid.max(1);
    let cell = |m: &Vec3| -> usize {
        let idx = |k: usize| {
            let span = (hi[k] - lo[k]).max(1e-9);
            (((m[k] - lo[k]) / span * g as f64) as usize).min(g - 1)
        };
        idx(1) * g + idx(0)
    };
    let mut cells: Vec<Vec<usize>> = vec![Vec::new(); g * g];
    for (i, m) in mid.iter().enumerate() {
        cells[cell(m)].push(i);
    }
    let cap = 64usize.max(s.max_total.div_ceil(g * g));
    let mut kept: Vec<usize> = Vec::new();
    for c in &cells {
        kept.extend(choose_sorted(rng, c.len(), cap).into_iter().map(|k| c[k]));
    }
    kept.sort_unstable();
    let kept: Vec<usize> = choose_sorted(rng, kept.len(), s.max_total)
        .into_iter()
        .map(|k| kept[k])
        .collect();
    (
        kept.iter().map(|&i| src[i]).collect(),
        kept.iter().map(|&i| dst[i]).collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use geoff3d_core::predictor::Map2;
    use geoff3d_core::rng::{rng_for, Stage};
    use geoff3d_core::{Pinhole, Se3};

    fn view(c2w: Se3) -> ArtifactView {
        let (w, h) = (64u32, 48u32);
        ArtifactView {
            c2w,
            intrinsics: Pinhole::new(60.0, 60.0, 32.0, 24.0, w, h),
            depth: Map2 {
                width: w,
                height: h,
                data: (0..w * h).map(|i| 50.0 + (i % 7) as f32).collect(),
            },
            confidence: Map2 {
                width: w,
                height: h,
                data: (0..w * h).map(|i| (i % 11) as f32).collect(),
            },
            rays: None,
        }
    }

    #[test]
    fn pairs_are_the_same_pixel_and_respect_the_caps() {
        let a = view(Se3::identity());
        let moved = Sim3::new(
            1.0,
            geoff3d_core::rotation::rot_z(0.2),
            Vec3::new(5.0, 0.0, 1.0),
        );
        let ident = Sim3::identity();
        let s = CorrespondenceSettings {
            max_per_view: 1000,
            ..Default::default()
        };
        let t = geoff3d_core::depth_map::confidence_threshold(
            &a.depth,
            &a.confidence,
            s.confidence_drop,
        );
        let sv = [SharedView {
            src: &a,
            src_transform: &ident,
            src_threshold: t,
            dst: &a,
            dst_transform: &moved,
            dst_threshold: t,
        }];
        let (src, dst) = pixel_correspondences(&sv, &s, &mut rng_for(3, Stage::EdgeAlign, 0));
        assert!(!src.is_empty() && src.len() <= 1000);
        for (p, q) in src.iter().zip(&dst) {
            assert!((moved.apply(p) - q).norm() < 1e-9);
        }
        // Deterministic for a seed.
        let again = pixel_correspondences(&sv, &s, &mut rng_for(3, Stage::EdgeAlign, 0));
        assert_eq!(again.0, src);
    }
}
