//! The ground-truth depth is exact: points unprojected from one view lie on the surface seen
//! by an overlapping view (pixel centres at +0.5, `Pinhole::pixel_ray`).

mod common;

use common::GtFiles;
use geoff3d_core::Vec3;
use geoff3d_synth::Preset;

fn point(g: &GtFiles, u: u32, v: u32) -> Option<Vec3> {
    let z = g.depth.get(u, v) as f64;
    (z > 0.0).then(|| g.c2w.apply(&g.k.unproject_pixel(u, v, z)))
}

/// For every valid pixel of `b`, the distance of its 3-D point to the plane through the
/// surrounding pixel centres of `a` where those are on one facet (coplanar, no depth jump)
/// and agree with it (not occluded). Returns the distances, sorted.
fn cross_check(a: &GtFiles, b: &GtFiles) -> Vec<f64> {
    let mut dists = Vec::new();
    let a_w2c = a.c2w.inverse();
    for v in 0..b.k.height {
        for u in 0..b.k.width {
            let Some(x) = point(b, u, v) else { continue };
            let Some((px, py)) = a.k.project(&a_w2c.apply(&x)) else {
                continue;
            };
            // Pixel centres around (px, py): (i + 0.5, j + 0.5) for i = floor(px − 0.5).
            let (i, j) = ((px - 0.5).floor(), (py - 0.5).floor());
            if i < 0.0 || j < 0.0 || i + 1.0 >= a.k.width as f64 || j + 1.0 >= a.k.height as f64 {
                continue;
            }
            let (i, j) = (i as u32, j as u32);
            let quad = [
                point(a, i, j),
                point(a, i + 1, j),
                point(a, i, j + 1),
                point(a, i + 1, j + 1),
            ];
            let [Some(p00), Some(p10), Some(p01), Some(p11)] = quad else {
                continue;
            };
            // No depth jump inside the quad (a roof edge next to the ground is also "coplanar").
            let z: Vec<f64> = [(i, j), (i + 1, j), (i, j + 1), (i + 1, j + 1)]
                .iter()
                .map(|&(p, q)| a.depth.get(p, q) as f64)
                .collect();
            let (zmin, zmax) = z.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            });
            if zmax - zmin > 0.015 * zmin {
                continue;
            }
            let nrm = (p10 - p00).cross(&(p01 - p00));
            if nrm.norm() < 1e-12 {
                continue;
            }
            let nrm = nrm.normalize();
            // Same planar facet: the fourth point lies on the plane of the other three.
            if nrm.dot(&(p11 - p00)).abs() > 1e-3 {
                continue;
            }
            let dist = nrm.dot(&(x - p00)).abs();
            // Further than 0.5 m: b sees a surface that a does not (occlusion), skip.
            if dist > 0.5 {
                continue;
            }
            dists.push(dist);
        }
    }
    dists.sort_by(f64::total_cmp);
    dists
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    geoff3d_core::stats::quantile_sorted(sorted, q).unwrap_or(f64::NAN)
}

#[test]
fn depth_reprojects_between_overlapping_views_to_under_a_centimetre() {
    for (preset, pitch) in [
        (Preset::Block, None),
        (Preset::Block, Some(-55.0)),
        (Preset::Corridor, None),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let mut opts = common::options(preset, 3, 4, 160, 120);
        opts.pitch_deg = pitch;
        let names = common::generate(dir.path(), &opts);
        let gt = common::read_gt(dir.path(), &names);
        let valid = gt[1].depth.data.iter().filter(|z| **z > 0.0).count();
        let d = cross_check(&gt[0], &gt[1]);
        assert!(
            d.len() > valid / 4,
            "{}: only {} of {valid} pixels checked",
            preset.name(),
            d.len()
        );
        // Pixels where b sees a surface a barely sees (a wall foot next to the ground) can
        // pass the facet filter; they are rare, so the bound is on the 99th percentile.
        let (median, p99) = (quantile(&d, 0.5), quantile(&d, 0.99));
        eprintln!(
            "{} pitch {pitch:?}: {} pixels, median {median:.2e} m, p99 {p99:.2e} m",
            preset.name(),
            d.len()
        );
        assert!(
            median < 1e-4 && p99 < 0.01,
            "{} pitch {pitch:?}: median {median} m, p99 {p99} m",
            preset.name()
        );
    }
}

#[test]
fn a_one_pixel_shift_would_be_detected() {
    // The check above is sharp: shifting the depth map down by one row breaks it.
    let dir = tempfile::tempdir().unwrap();
    let mut opts = common::options(Preset::Block, 3, 4, 160, 120);
    opts.pitch_deg = Some(-55.0);
    let names = common::generate(dir.path(), &opts);
    let mut gt = common::read_gt(dir.path(), &names);
    let (w, h) = (gt[1].depth.width as usize, gt[1].depth.height as usize);
    let shifted: Vec<f32> = (0..w * h)
        .map(|i| if i < w { 0.0 } else { gt[1].depth.data[i - w] })
        .collect();
    gt[1].depth.data = shifted;
    let d = cross_check(&gt[0], &gt[1]);
    let median = quantile(&d, 0.5);
    eprintln!("shifted: median {median:.2e} m");
    assert!(
        median > 0.01,
        "a shifted depth map should disagree, median {median}"
    );
}
