//! The simulated predictor against the ground truth it was built from.

mod common;

use geoff3d_core::predictor::{ChunkInput, ChunkView, Map2, OutputFrame, PredictError, Predictor};
use geoff3d_core::rotation::rotation_angle_between;
use geoff3d_core::sim3::umeyama;
use geoff3d_core::Vec3;
use geoff3d_io::Scene;
use geoff3d_synth::{Preset, Profile, SimulatedPredictor};

fn scene(dir: &std::path::Path, views: usize, w: u32, h: u32) -> Scene {
    let names = common::generate(dir, &common::options(Preset::Block, 21, views, w, h));
    common::scene_from_files(dir, &names)
}

/// A chunk of the given views with the SPEC-SLRF §5 normalisation of their GT centres.
fn chunk(scene: &Scene, ids: &[usize], chunk_id: usize, work: Option<(u32, u32)>) -> ChunkInput {
    let centres: Vec<Vec3> = ids
        .iter()
        .map(|&i| scene.views[i].gt_c2w.unwrap().t)
        .collect();
    let centre = centres.iter().sum::<Vec3>() / centres.len() as f64;
    let mut scale = centres.iter().map(|c| (c - centre).norm()).sum::<f64>() / centres.len() as f64;
    if scale < 1e-6 {
        scale = 1.0;
    }
    let views = ids
        .iter()
        .map(|&i| {
            let v = &scene.views[i];
            let (w, h) = work.unwrap_or((v.width, v.height));
            ChunkView {
                name: v.name.clone(),
                scene_index: i,
                width: w,
                height: h,
                image: None,
                translation_prior: Some((v.gt_c2w.unwrap().t - centre) / scale),
                rotation_prior: None,
                intrinsics: None,
                depth_prior: None,
                is_core: true,
            }
        })
        .collect();
    ChunkInput {
        chunk_id,
        seed: 5,
        centre,
        scale,
        views,
    }
}

fn gt_depth(scene: &Scene, i: usize, w: u32, h: u32) -> Map2 {
    let d = geoff3d_io::depth::read_depth(scene.views[i].depth_path.as_ref().unwrap()).unwrap();
    geoff3d_io::depth::resize_nearest(&d, w, h)
}

#[test]
fn anchored_without_errors_reproduces_the_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let sc = scene(dir.path(), 6, 64, 48);
    let pred = SimulatedPredictor::new(&sc, Profile::anchored().without_errors()).unwrap();
    assert_eq!(pred.name(), "simulated:anchored");
    assert_eq!(pred.capabilities().output_frame, OutputFrame::World);
    for work in [None, Some((32, 24))] {
        let ids: Vec<usize> = (0..6).collect();
        let input = chunk(&sc, &ids, 0, work);
        let out = pred.predict(&input).unwrap();
        assert_eq!(out.frame, OutputFrame::World);
        for (vp, &i) in out.views.iter().zip(&ids) {
            let gt = sc.views[i].gt_c2w.unwrap();
            let (w, h) = work.unwrap_or((64, 48));
            let k = sc.views[i].intrinsics.unwrap().resized(w, h);
            assert!((vp.c2w.t - (gt.t - input.centre) / input.scale).norm() < 1e-9);
            assert!((vp.c2w.r - gt.r).norm() < 1e-9);
            assert!(
                (vp.intrinsics.fx - k.fx).abs() < 1e-9 && (vp.intrinsics.cx - k.cx).abs() < 1e-9
            );
            let d = gt_depth(&sc, i, w, h);
            assert_eq!((vp.depth.width, vp.depth.height), (w, h));
            for v in 0..h {
                for u in 0..w {
                    let g = d.get(u, v) as f64;
                    let got = vp.depth.get(u, v);
                    assert_eq!(got, (g / input.scale) as f32, "depth at ({u}, {v})");
                    if g > 0.0 {
                        let x =
                            (gt.apply(&k.unproject_pixel(u, v, g)) - input.centre) / input.scale;
                        let p = vp.points[(v * w + u) as usize];
                        for c in 0..3 {
                            assert!(
                                (p[c] as f64 - x[c]).abs() <= 1e-6 * (1.0 + x[c].abs()),
                                "point at ({u}, {v})"
                            );
                        }
                        assert_eq!(vp.confidence.get(u, v), 1.0);
                    }
                }
            }
        }
    }
}

#[test]
fn free_output_aligned_by_umeyama_matches_within_the_configured_noise() {
    let dir = tempfile::tempdir().unwrap();
    let sc = scene(dir.path(), 24, 32, 24);
    let profile = Profile::free();
    let pred = SimulatedPredictor::new(&sc, profile.clone()).unwrap();
    assert_eq!(pred.capabilities().output_frame, OutputFrame::Arbitrary);
    let ids: Vec<usize> = (0..24).collect();
    let input = chunk(&sc, &ids, 3, None);
    let out = pred.predict(&input).unwrap();
    assert_eq!(out.frame, OutputFrame::Arbitrary);
    // Metric GT centres and predicted centres in the arbitrary frame.
    let gt: Vec<Vec3> = ids.iter().map(|&i| sc.views[i].gt_c2w.unwrap().t).collect();
    let got: Vec<Vec3> = out.views.iter().map(|v| v.c2w.t).collect();
    let sim = umeyama(&got, &gt, true).unwrap();
    // The random frame scale (0.2–5) times the normalisation scale is undone by the fit.
    let frame_scale = input.scale / sim.s;
    assert!(
        (0.19..=5.3).contains(&frame_scale),
        "frame scale {frame_scale}"
    );
    let res: Vec<f64> = got
        .iter()
        .zip(&gt)
        .map(|(p, q)| (sim.apply(p) - q).norm())
        .collect();
    let rms = (res.iter().map(|r| r * r).sum::<f64>() / res.len() as f64).sqrt();
    // Expected: per-view centre noise (σ√3) plus the deformation at the chunk's ends.
    let extent = gt
        .iter()
        .map(|c| (c - input.centre).norm())
        .fold(0.0, f64::max);
    let sigma_c = profile.view.centre_sigma_m * 3f64.sqrt();
    let deform = (profile.deformation.bow_sigma + profile.deformation.scale_drift_sigma) * extent;
    let bound = 3.0 * (sigma_c + deform + profile.chunk.translation_sigma_m);
    assert!(
        rms < bound,
        "RMS {rms} m above the configured noise bound {bound} m"
    );
    assert!(
        rms > 0.3 * profile.view.centre_sigma_m,
        "RMS {rms} m: the configured noise is missing"
    );
    // Rotations agree after the fit within a few times the per-view rotation noise.
    for (v, &i) in out.views.iter().zip(&ids) {
        let ang =
            rotation_angle_between(&(sim.r * v.c2w.r), &sc.views[i].gt_c2w.unwrap().r).to_degrees();
        assert!(
            ang < 6.0 * profile.view.rotation_sigma_deg + 2.0 * profile.chunk.tilt_sigma_deg + 1.0,
            "rotation error {ang}°"
        );
    }
}

fn centre_rms(pred: &SimulatedPredictor, sc: &Scene, ids: &[usize]) -> f64 {
    let mut sq = Vec::new();
    for chunk_id in 0..4 {
        let input = chunk(sc, ids, chunk_id, Some((16, 12)));
        let out = pred.predict(&input).unwrap();
        for (v, &i) in out.views.iter().zip(ids) {
            let gt = sc.views[i].gt_c2w.unwrap().t;
            sq.push((v.c2w.t * input.scale + input.centre - gt).norm_squared());
        }
    }
    (sq.iter().sum::<f64>() / sq.len() as f64).sqrt()
}

#[test]
fn errors_scale_with_the_profile_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let sc = scene(dir.path(), 16, 32, 24);
    let ids: Vec<usize> = (0..16).collect();
    let mut base = Profile::anchored().without_errors();
    base.view.centre_sigma_m = 0.2;
    let mut double = base.clone();
    double.view.centre_sigma_m = 0.4;
    let r1 = centre_rms(&SimulatedPredictor::new(&sc, base).unwrap(), &sc, &ids);
    let r2 = centre_rms(&SimulatedPredictor::new(&sc, double).unwrap(), &sc, &ids);
    assert!(
        (r1 / (0.2 * 3f64.sqrt()) - 1.0).abs() < 0.3,
        "RMS {r1} for σ = 0.2 m per axis"
    );
    assert!((1.7..2.3).contains(&(r2 / r1)), "doubling σ: {r1} → {r2}");

    // Depth pixel noise: relative depth error RMS follows σ.
    let depth_rms = |sigma: f64| {
        let mut p = Profile::anchored().without_errors();
        p.depth.pixel_noise_sigma = sigma;
        let pred = SimulatedPredictor::new(&sc, p).unwrap();
        let input = chunk(&sc, &ids[..4], 9, None);
        let out = pred.predict(&input).unwrap();
        let mut sq = Vec::new();
        for (v, &i) in out.views.iter().zip(&ids) {
            let g = gt_depth(&sc, i, 32, 24);
            for (a, b) in v.depth.data.iter().zip(&g.data) {
                if *b > 0.0 {
                    sq.push((*a as f64 * input.scale / *b as f64 - 1.0).powi(2));
                }
            }
        }
        (sq.iter().sum::<f64>() / sq.len() as f64).sqrt()
    };
    let (d1, d2) = (depth_rms(0.003), depth_rms(0.006));
    assert!((d1 / 0.003 - 1.0).abs() < 0.2, "depth noise RMS {d1}");
    assert!(
        (1.7..2.3).contains(&(d2 / d1)),
        "doubling depth σ: {d1} → {d2}"
    );
}

#[test]
fn a_view_gets_different_errors_in_different_chunks_and_the_same_in_the_same() {
    let dir = tempfile::tempdir().unwrap();
    let sc = scene(dir.path(), 8, 16, 12);
    let pred = SimulatedPredictor::new(&sc, Profile::anchored()).unwrap();
    let a = pred
        .predict(&chunk(&sc, &[0, 1, 2, 3, 4], 0, None))
        .unwrap();
    let again = pred
        .predict(&chunk(&sc, &[0, 1, 2, 3, 4], 0, None))
        .unwrap();
    let b = pred
        .predict(&chunk(&sc, &[0, 1, 2, 3, 4], 1, None))
        .unwrap();
    assert_eq!(a.views[2].c2w, again.views[2].c2w);
    assert_eq!(a.views[2].depth, again.views[2].depth);
    assert_ne!(a.views[2].c2w, b.views[2].c2w);
    assert_ne!(a.views[2].depth, b.views[2].depth);
}

#[test]
fn depth_priors_shrink_the_depth_error_and_confidence_tracks_it() {
    let dir = tempfile::tempdir().unwrap();
    let sc = scene(dir.path(), 6, 64, 48);
    let mut p = Profile::anchored().without_errors();
    p.depth.bias_sigma = 0.02;
    p.depth.warp_sigma = 0.01;
    let shrink = p.depth_prior.shrink;
    let pred = SimulatedPredictor::new(&sc, p).unwrap();
    let ids: Vec<usize> = (0..6).collect();
    let mut input = chunk(&sc, &ids, 2, None);
    let rel_err = |out: &geoff3d_core::predictor::ChunkPrediction, scale: f64| {
        let mut e = Vec::new();
        for (v, &i) in out.views.iter().zip(&ids) {
            let g = gt_depth(&sc, i, 64, 48);
            for (a, b) in v.depth.data.iter().zip(&g.data) {
                if *b > 0.0 {
                    e.push((*a as f64 * scale / *b as f64 - 1.0).abs());
                }
            }
        }
        geoff3d_core::stats::mean(&e).unwrap()
    };
    let without = rel_err(&pred.predict(&input).unwrap(), input.scale);
    // A perfect prior (the truth in normalised units) on every view.
    for (v, &i) in input.views.iter_mut().zip(&ids) {
        let mut d = gt_depth(&sc, i, 64, 48);
        d.data
            .iter_mut()
            .for_each(|z| *z = (*z as f64 / input.scale) as f32);
        v.depth_prior = Some(d);
    }
    let with = rel_err(&pred.predict(&input).unwrap(), input.scale);
    assert!(
        (with / without - (1.0 - shrink)).abs() < 0.05,
        "prior: error {without} → {with}, expected ×{}",
        1.0 - shrink
    );

    // Confidence: the least confident quarter holds the largest errors (default profile).
    let pred = SimulatedPredictor::new(&sc, Profile::anchored()).unwrap();
    let input = chunk(&sc, &ids, 2, None);
    let out = pred.predict(&input).unwrap();
    let (mut low, mut high) = (Vec::new(), Vec::new());
    for (v, &i) in out.views.iter().zip(&ids) {
        let g = gt_depth(&sc, i, 64, 48);
        let valid: Vec<f32> = v
            .confidence
            .data
            .iter()
            .zip(&g.data)
            .filter(|(_, z)| **z > 0.0)
            .map(|(c, _)| *c)
            .collect();
        let q = geoff3d_core::stats::quantile_f32(&valid, 0.25).unwrap();
        // Error relative to the view's own median ratio (removes bias and chunk scale).
        let ratios: Vec<f64> = v
            .depth
            .data
            .iter()
            .zip(&g.data)
            .filter(|(_, z)| **z > 0.0)
            .map(|(a, z)| *a as f64 * input.scale / *z as f64)
            .collect();
        let med = geoff3d_core::stats::median(&ratios).unwrap();
        for ((c, a), z) in v.confidence.data.iter().zip(&v.depth.data).zip(&g.data) {
            if *z > 0.0 {
                let e = (*a as f64 * input.scale / *z as f64 / med - 1.0).abs();
                if *c < q {
                    low.push(e)
                } else {
                    high.push(e)
                }
            }
        }
    }
    let (el, eh) = (
        geoff3d_core::stats::mean(&low).unwrap(),
        geoff3d_core::stats::mean(&high).unwrap(),
    );
    assert!(
        el > 2.0 * eh,
        "low-confidence error {el} should exceed the rest {eh}"
    );
}

#[test]
fn refuses_scenes_without_ground_truth_and_unknown_views() {
    let dir = tempfile::tempdir().unwrap();
    let mut sc = scene(dir.path(), 4, 16, 12);
    let pred = SimulatedPredictor::new(&sc, Profile::anchored()).unwrap();
    let mut input = chunk(&sc, &[0, 1, 2], 0, None);
    input.views[1].name = "not-there.png".into();
    assert!(
        matches!(pred.predict(&input), Err(PredictError::BadView { name, .. }) if name == "not-there.png")
    );
    let mut small = Profile::anchored();
    small.max_views = 2;
    let pred2 = SimulatedPredictor::new(&sc, small).unwrap();
    assert!(matches!(
        pred2.predict(&chunk(&sc, &[0, 1, 2], 0, None)),
        Err(PredictError::TooManyViews { got: 3, max: 2 })
    ));
    sc.views[2].gt_c2w = None;
    let err = SimulatedPredictor::new(&sc, Profile::anchored())
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains(&sc.views[2].name) && err.contains("ground-truth camera"),
        "{err}"
    );
    sc.views[2].exclude("test");
    sc.views[3].depth_path = None;
    let err = SimulatedPredictor::new(&sc, Profile::anchored())
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains(&sc.views[3].name) && err.contains("depth"),
        "{err}"
    );
}
