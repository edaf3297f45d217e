//! Properties of the plan the issue names, on synthetic layouts and on the real survey.

use geoff3d_slrf::plan::footprint::FootprintMode;
use geoff3d_slrf::plan::grid::grid_scene;
use geoff3d_slrf::plan::{plan_scene, Pipeline, PlanSettings};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

fn check_invariants(plan: &geoff3d_slrf::Plan, n_used: usize) {
    let m = plan.max_views;
    let mut core_count: BTreeMap<usize, usize> = BTreeMap::new();
    let mut core_chunk: BTreeMap<usize, usize> = BTreeMap::new();
    for c in &plan.chunks {
        let total = c.core_views.len() + c.seam_views.len();
        assert!(total <= m, "chunk {} has {total} views", c.id);
        for &v in &c.core_views {
            *core_count.entry(v).or_default() += 1;
            core_chunk.insert(v, c.id);
        }
        let core: BTreeSet<_> = c.core_views.iter().collect();
        assert!(c.seam_views.iter().all(|s| !core.contains(s)));
    }
    assert_eq!(
        core_count.len(),
        n_used,
        "every used view is core somewhere"
    );
    assert!(
        core_count.values().all(|&k| k == 1),
        "every view is core exactly once"
    );
    // Ids follow processing order; neighbour lists are symmetric.
    for (i, c) in plan.chunks.iter().enumerate() {
        assert_eq!((c.id, c.order), (i, i));
        for &n in &c.neighbors {
            assert!(plan.chunks[n].neighbors.contains(&c.id));
        }
    }
    // Seam views come from neighbouring chunks.
    if plan.pipeline == Pipeline::Hierarchical {
        for c in &plan.chunks {
            for s in &c.seam_views {
                assert!(
                    c.neighbors.contains(&core_chunk[s]),
                    "seam view of chunk {} from a non-neighbour",
                    c.id
                );
            }
        }
    }
}

#[test]
fn grid_of_1000_views() {
    let scene = grid_scene(1000, 100.0);
    let plan = plan_scene(&scene, &PlanSettings::default(), &|_, _| {}).unwrap();
    check_invariants(&plan, 1000);
    assert!(plan
        .chunks
        .iter()
        .all(|c| c.core_views.len() <= plan.target_core && c.core_views.len() >= 8));
    // With 75 % / 60 % overlap every chunk has room for seams and gets them.
    assert!(plan
        .chunks
        .iter()
        .all(|c| c.core_views.len() + c.seam_views.len() == 30));
    // The first chunk is the one nearest the survey centre.
    let s = scene
        .views
        .iter()
        .map(|v| v.translation_prior.unwrap())
        .fold([0.0, 0.0], |a, p| [a[0] + p.x, a[1] + p.y]);
    let mean = [s[0] / 1000.0, s[1] / 1000.0];
    let d = |c: &geoff3d_slrf::plan::PlanChunk| {
        ((c.centre[0] - mean[0]).powi(2) + (c.centre[1] - mean[1]).powi(2)).sqrt()
    };
    let d0 = d(&plan.chunks[0]);
    assert!(plan.chunks.iter().all(|c| d(c) >= d0));
    // Deterministic.
    let again = plan_scene(&scene, &PlanSettings::default(), &|_, _| {}).unwrap();
    assert_eq!(
        serde_json::to_string(&plan).unwrap(),
        serde_json::to_string(&again).unwrap()
    );
}

#[test]
fn other_sizes_and_chunk_limits_never_drop_views() {
    for (n, m) in [(37, 30), (250, 20), (500, 12), (64, 40), (3, 30), (2, 2)] {
        let scene = grid_scene(n, 80.0);
        let settings = PlanSettings {
            max_views: m,
            ..Default::default()
        };
        let plan = plan_scene(&scene, &settings, &|_, _| {}).unwrap();
        check_invariants(&plan, n);
    }
}

#[test]
fn temporal_partition() {
    let scene = grid_scene(200, 100.0);
    let settings = PlanSettings {
        pipeline: Pipeline::Temporal,
        ..Default::default()
    };
    let plan = plan_scene(&scene, &settings, &|_, _| {}).unwrap();
    check_invariants(&plan, 200);
    assert_eq!(plan.chunks[1].seam.len(), 8);
    assert_eq!(plan.chunks[0].key, "t0");
    assert_eq!(plan.chunks[1].neighbors, vec![0, 2]);
}

#[test]
fn too_few_or_coincident_views_are_refused() {
    let mut scene = grid_scene(5, 100.0);
    for v in &mut scene.views[1..] {
        v.exclude("test");
    }
    let err = plan_scene(&scene, &PlanSettings::default(), &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("at least 2"), "{err}");
    let mut scene = grid_scene(5, 100.0);
    for v in &mut scene.views {
        v.translation_prior = Some(geoff3d_core::Vec3::new(1.0, 2.0, 3.0));
    }
    let err = plan_scene(&scene, &PlanSettings::default(), &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("one point"), "{err}");
}

#[test]
fn mirafiori_plan() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/mirafiori/images");
    let scene = geoff3d_io::load_scene(&root).unwrap();
    let plan = plan_scene(&scene, &PlanSettings::default(), &|_, _| {}).unwrap();
    assert_eq!(plan.n_used(), 33);
    check_invariants(&plan, 33);
    // 33 views, target 21: two leaves along the strips.
    assert_eq!(plan.chunks.len(), 2);
    // Ground from the DJI relative altitude: ~44.5 m below the first camera.
    assert_eq!(
        plan.ground_height.source,
        geoff3d_slrf::plan::GroundSource::RelativeAltitude
    );
    assert!(
        (plan.ground_height.value + 44.5).abs() < 1.0,
        "{:?}",
        plan.ground_height
    );
    // Footprints of a 1913-px focal length at ~44.5 m: about 37 m × 30 m.
    let f = plan.views[0].footprint.unwrap();
    let (w, h) = (f[2] - f[0], f[3] - f[1]);
    assert!(w > 25.0 && w < 45.0 && h > 25.0 && h < 45.0, "{w} × {h}");
    let json = serde_json::to_value(&plan).unwrap();
    assert_eq!(json["target_core"], 21);
    assert!(json["origin"]["lat"].as_f64().unwrap() > 45.0);
    assert_eq!(json["chunks"][0]["id"], 0);
    assert_eq!(json["views"][0]["footprint"].as_array().unwrap().len(), 4);
}

#[test]
fn depth_footprints_fall_back_to_the_plane_without_depth_maps() {
    let scene = grid_scene(40, 100.0);
    let mut settings = PlanSettings::default();
    settings.footprints.mode = FootprintMode::Depth;
    let plan = plan_scene(&scene, &settings, &|_, _| {}).unwrap();
    assert!(plan
        .notes
        .iter()
        .any(|n| n.contains("depth footprint unavailable")));
    check_invariants(&plan, 40);
}

#[test]
fn depth_footprints_from_depth_maps() {
    // Nadir views over flat ground 100 m below, with exact depth maps.
    use geoff3d_core::predictor::Map2;
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("depth")).unwrap();
    let mut scene = grid_scene(20, 100.0);
    for v in &mut scene.views {
        let k = v.intrinsics.unwrap().resized(80, 60);
        v.intrinsics = Some(k);
        v.width = 80;
        v.height = 60;
        let p = dir
            .path()
            .join("depth")
            .join(format!("{}.npy", geoff3d_io::natural::stem(&v.name)));
        geoff3d_io::npy::write_npy(
            &p,
            &Map2 {
                width: 80,
                height: 60,
                data: vec![100.0; 4800],
            },
        )
        .unwrap();
        v.depth_path = Some(p);
    }
    let mut settings = PlanSettings::default();
    settings.footprints.mode = FootprintMode::Depth;
    let depth_plan = plan_scene(&scene, &settings, &|_, _| {}).unwrap();
    let plane_plan = plan_scene(&scene, &PlanSettings::default(), &|_, _| {}).unwrap();
    for (a, b) in depth_plan.views.iter().zip(&plane_plan.views) {
        let (fa, fb) = (a.footprint.unwrap(), b.footprint.unwrap());
        // Same ground seen; the depth box is the 2–98 % quantile box of a stride-8 sample, so
        // it is a little smaller than the full image footprint.
        let (wa, wb) = (fa[2] - fa[0], fb[2] - fb[0]);
        assert!(wa < wb && wa > 0.8 * wb, "{wa} vs {wb}");
        let (ca, cb) = (0.5 * (fa[0] + fa[2]), 0.5 * (fb[0] + fb[2]));
        assert!((ca - cb).abs() < 0.1 * wb);
    }
}

#[test]
fn a_ground_plane_at_the_cameras_is_refused_unless_forced() {
    // What a survey without any height-above-ground tag used to get silently: the default
    // ground at z = 0, the cameras' own height.
    // GNSS noise puts two thirds of them a little below it.
    let mut scene = grid_scene(200, 100.0);
    for (i, v) in scene.views.iter_mut().enumerate() {
        v.height_above_ground = None;
        v.translation_prior.as_mut().unwrap().z = if i % 3 == 0 { 0.1 } else { -0.1 };
    }
    let err = plan_scene(&scene, &PlanSettings::default(), &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("133 of 200 views are not above the ground plane")
            && err.contains("--ground-height"),
        "{err}"
    );
    let given = PlanSettings {
        ground_height: Some(-100.0),
        ..Default::default()
    };
    let plan = plan_scene(&scene, &given, &|_, _| {}).unwrap();
    assert!(plan.warnings.is_empty());
    check_invariants(&plan, 200);
    let forced = PlanSettings {
        force: true,
        ..Default::default()
    };
    let plan = plan_scene(&scene, &forced, &|_, _| {}).unwrap();
    assert_eq!(plan.warnings.len(), 1);
    assert!(
        plan.warnings[0].contains("--force-plan"),
        "{:?}",
        plan.warnings
    );
}

#[test]
fn surveys_thousands_of_kilometres_apart_are_refused() {
    let mut scene = grid_scene(120, 100.0);
    for v in scene.views.iter_mut().skip(60) {
        let t = v.translation_prior.as_mut().unwrap();
        t.x += 2.5e6;
    }
    let err = plan_scene(&scene, &PlanSettings::default(), &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("2 groups") && err.contains("separate surveys"),
        "{err}"
    );
}
