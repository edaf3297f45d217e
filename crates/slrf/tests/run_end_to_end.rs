//! SLRF end to end on small simulated surveys: the simulated predictor over a generated block
//! scene, checked against the scene's ground truth; resume from artifacts; failed chunks.

use geoff3d_core::predictor::{Capabilities, ChunkInput, ChunkPrediction, PredictError, Predictor};
use geoff3d_io::cameras_json::read_cameras_json;
use geoff3d_io::Scene;
use geoff3d_slrf::plan::{plan_scene, Pipeline, Plan, PlanSettings};
use geoff3d_slrf::run::infer::ChunkStatus;
use geoff3d_slrf::run::report::RunReport;
use geoff3d_slrf::run::{reconstruct, OutputMode, RunRequest, RunSettings};
use geoff3d_slrf::SlrfError;
use geoff3d_synth::{generate_scene, Preset, Profile, SimulatedPredictor, SynthOptions};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;

/// The small block scene of these tests.
fn synth_options() -> SynthOptions {
    let mut o = SynthOptions::new(Preset::Block, 3);
    o.views = Some(60);
    o.width = 128;
    o.height = 96;
    o
}

/// One generated block scene shared by the tests (kept for the whole test binary).
fn scene_dir() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        generate_scene(&synth_options(), dir.path(), &|_| {}, &|| {}).unwrap();
        dir
    })
    .path()
}

fn load() -> (Scene, Plan) {
    let scene = geoff3d_io::load_scene(scene_dir()).unwrap();
    let plan = plan_scene(&scene, &PlanSettings::default(), &|_, _| {}).unwrap();
    (scene, plan)
}

fn run(
    scene: &Scene,
    plan: &Plan,
    p: &dyn Predictor,
    s: &RunSettings,
    out: &Path,
    mode: OutputMode,
) -> Result<RunReport, SlrfError> {
    let req = RunRequest {
        scene,
        plan,
        predictor: p,
        settings: s,
        out,
        mode,
        timings_before: vec![],
        report_extra: Default::default(),
        ortho_tasks: None,
    };
    reconstruct(&req, &|_| {})
}

/// A run with the default settings that must succeed.
fn run_default(
    scene: &Scene,
    plan: &Plan,
    p: &dyn Predictor,
    out: &Path,
    mode: OutputMode,
) -> RunReport {
    run(scene, plan, p, &RunSettings::default(), out, mode).unwrap()
}

/// Median camera-centre error against GT, without any alignment (georeferenced output).
fn median_centre_error(scene: &Scene, out: &Path) -> f64 {
    let cams = read_cameras_json(&out.join("cameras.json")).unwrap();
    let mut e: Vec<f64> = cams
        .cameras
        .iter()
        .map(|c| {
            let gt = scene.view_by_name(&c.name).unwrap().gt_c2w.unwrap();
            (c.pose().t - gt.t).norm()
        })
        .collect();
    e.sort_by(f64::total_cmp);
    e[e.len() / 2]
}

#[test]
fn anchored_run_is_georeferenced_and_complete() {
    let (scene, plan) = load();
    assert!(plan.chunks.len() >= 3);
    let out = tempfile::tempdir().unwrap();
    let p = SimulatedPredictor::new(&scene, Profile::anchored()).unwrap();
    let r = run_default(&scene, &plan, &p, out.path(), OutputMode::Fresh);
    assert_eq!(r.counts.chunks_failed, 0);
    assert_eq!(r.counts.cameras_written, 60);
    assert!(r.counts.points > 10_000);
    for f in [
        "points.ply",
        "points.laz",
        "cameras.json",
        "plan.json",
        "report.json",
        "sparse/0/images.txt",
        "chunks/alignment.json",
    ] {
        assert!(out.path().join(f).exists(), "{f} missing");
    }
    // Post-alignment edges were estimated from real correspondences, never tilting.
    assert!(
        r.edges
            .iter()
            .all(|e| e.transform.valid && e.transform.tilt_deg < 1e-9),
        "{:?}",
        r.edges
    );
    assert!(r.global.valid && r.global.tilt_deg < 1e-9);
    // Without any evaluation alignment the cameras sit on the GT within the simulated noise.
    let err = median_centre_error(&scene, out.path());
    assert!(err < 0.5, "median centre error {err} m");
    // Each cell keeps its highest point, so the simulated per-view depth bias (1% of ~100 m,
    // several views per cell) lifts the DSM by about the expected maximum of those biases:
    // measured +1.9 m mean, 1.6 m median |error| at 2.4 m cells. A wrong zone, datum or
    // grid would be off by far more.
    let acc = dsm_accuracy(&r, out.path());
    assert!(acc.completeness > 0.97, "{acc:?}");
    assert!(
        acc.mean_error_m.abs() < 2.5 && acc.median_abs_error_m < 2.0,
        "{acc:?}"
    );
    // Measured 26.9 dB over 94% of the render's cells.
    let (psnr, covered) = ortho_psnr(&r, out.path());
    assert!(psnr > 24.0 && covered > 0.9, "{psnr} dB, {covered}");
}

/// The DSM of a run read back from dsm.tif and scored against the scene's exact surface.
fn dsm_accuracy(r: &RunReport, out: &Path) -> geoff3d_synth::surface_truth::DsmAccuracy {
    let dsm = r.outputs.dsm.as_ref().expect("dsm.tif written");
    assert!(r.outputs.files.contains(&"dsm.tif".to_string()));
    let truth = geoff3d_synth::plan_scene(&synth_options()).unwrap();
    let cams: Vec<_> = truth.poses.iter().map(|p| (*p, truth.intrinsics)).collect();
    let (grid, acc) = geoff3d_synth::surface_truth::dsm_file_accuracy(
        &truth.world,
        truth.origin,
        &cams,
        &out.join("dsm.tif"),
    )
    .unwrap();
    assert_eq!(
        (grid.epsg, grid.cell, grid.west, grid.north),
        (dsm.epsg, dsm.resolution_m, dsm.west, dsm.north)
    );
    acc
}

/// The orthophoto read back from orthophoto.tif against the scene's orthographic render:
/// (PSNR dB, fraction of the render's cells covered).
fn ortho_psnr(r: &RunReport, out: &Path) -> (f64, f64) {
    let ortho = r.outputs.ortho.as_ref().expect("orthophoto.tif written");
    let truth = geoff3d_synth::plan_scene(&synth_options()).unwrap();
    let (grid, psnr, covered) = geoff3d_synth::surface_truth::ortho_file_psnr(
        &truth.world,
        truth.origin,
        &out.join("orthophoto.tif"),
    )
    .unwrap();
    assert_eq!((grid.epsg, grid.cell), (ortho.epsg, ortho.resolution_m));
    (psnr, covered)
}

#[test]
fn exact_predictor_reproduces_ground_truth() {
    let (scene, plan) = load();
    let out = tempfile::tempdir().unwrap();
    let p = SimulatedPredictor::new(&scene, Profile::anchored().without_errors()).unwrap();
    let r = run_default(&scene, &plan, &p, out.path(), OutputMode::Fresh);
    assert!(median_centre_error(&scene, out.path()) < 1e-3);
    // The orthophoto resamples 128 × 96 renders at their own GSD: the blur of that resampling
    // bounds the PSNR (measured 27.2 dB, 95% of the render's cells covered).
    let (psnr, covered) = ortho_psnr(&r, out.path());
    assert!(psnr > 25.0 && covered > 0.9, "{psnr} dB, {covered}");
    // An exact cloud: only the cells' discretisation (highest point vs the centre's height).
    let acc = dsm_accuracy(&r, out.path());
    assert!(
        acc.completeness > 0.98 && acc.median_abs_error_m < 0.1,
        "{acc:?}"
    );
    for e in &r.edges {
        assert!(
            e.transform.translation.iter().all(|t| t.abs() < 1e-3),
            "{e:?}"
        );
        assert!(e.transform.yaw_deg.abs() < 1e-4, "{e:?}");
    }
}

fn files_of(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    [
        "points.ply",
        "points.laz",
        "cameras.json",
        "plan.json",
        "sparse/0/cameras.txt",
        "sparse/0/images.txt",
        "sparse/0/points3D.txt",
        "chunks/alignment.json",
    ]
    .iter()
    .map(|f| {
        (
            PathBuf::from(f),
            std::fs::read(dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}")),
        )
    })
    .collect()
}

#[test]
fn resume_after_losing_chunks_is_byte_identical_and_misuse_is_refused() {
    let (scene, plan) = load();
    let p = SimulatedPredictor::new(&scene, Profile::anchored()).unwrap();
    let s = RunSettings::with_align(geoff3d_slrf::run::AlignChoice::Ga, 7);
    let a = tempfile::tempdir().unwrap();
    run(&scene, &plan, &p, &s, a.path(), OutputMode::Fresh).unwrap();
    let b = tempfile::tempdir().unwrap();
    run(&scene, &plan, &p, &s, b.path(), OutputMode::Fresh).unwrap();
    // An interrupted run: only the first chunk's artifact survived, plus a half-written file.
    for k in 1..plan.chunks.len() {
        std::fs::remove_file(geoff3d_io::chunk_artifact::artifact_path(
            &b.path().join("chunks"),
            k,
        ))
        .unwrap();
    }
    std::fs::write(
        b.path().join("chunks/chunk_00001.safetensors.99.partial"),
        b"junk",
    )
    .unwrap();
    for f in ["points.ply", "cameras.json", "report.json"] {
        std::fs::remove_file(b.path().join(f)).unwrap();
    }
    // Without --resume or --force the directory is refused.
    let e = run(&scene, &plan, &p, &s, b.path(), OutputMode::Fresh).unwrap_err();
    assert!(e.to_string().contains("--resume"), "{e}");
    let r = run(&scene, &plan, &p, &s, b.path(), OutputMode::Resume).unwrap();
    assert_eq!(r.counts.chunks_resumed, 1);
    assert_eq!(r.counts.chunks_predicted, plan.chunks.len() - 1);
    for ((name, x), (_, y)) in files_of(a.path()).into_iter().zip(files_of(b.path())) {
        assert!(x == y, "{} differs after resume", name.display());
    }
    assert!(!b
        .path()
        .join("chunks/chunk_00001.safetensors.99.partial")
        .exists());
    // Resuming with other settings is refused; --force replaces the run.
    let other = RunSettings::with_align(geoff3d_slrf::run::AlignChoice::Ga, 8);
    let e = run(&scene, &plan, &p, &other, b.path(), OutputMode::Resume).unwrap_err();
    assert!(e.to_string().contains("other inputs or settings"), "{e}");
    let r = run(&scene, &plan, &p, &other, b.path(), OutputMode::Force).unwrap();
    assert_eq!(r.counts.chunks_resumed, 0);
}

#[test]
fn free_frame_predictor_is_placed_by_sim3() {
    let (scene, plan) = load();
    let out = tempfile::tempdir().unwrap();
    let p = SimulatedPredictor::new(&scene, Profile::free()).unwrap();
    let r = run_default(&scene, &plan, &p, out.path(), OutputMode::Fresh);
    assert!(r
        .chunks
        .iter()
        .all(|c| c.leaf.as_ref().unwrap().estimator
            == geoff3d_slrf::align::estimate::Estimator::Sim3));
    let err = median_centre_error(&scene, out.path());
    assert!(err < 3.0, "median centre error {err} m");
}

#[test]
fn temporal_pipeline_chains_windows_without_propagation() {
    let scene = geoff3d_io::load_scene(scene_dir()).unwrap();
    let settings = PlanSettings {
        pipeline: Pipeline::Temporal,
        ..Default::default()
    };
    let plan = plan_scene(&scene, &settings, &|_, _| {}).unwrap();
    let out = tempfile::tempdir().unwrap();
    let p = SimulatedPredictor::new(&scene, Profile::anchored()).unwrap();
    let mut s = RunSettings::with_align(geoff3d_slrf::run::AlignChoice::Sim3, 0);
    s.propagation = false;
    let r = run(&scene, &plan, &p, &s, out.path(), OutputMode::Fresh).unwrap();
    assert_eq!(r.edges.len(), plan.chunks.len() - 1);
    assert!(r.edges.iter().all(|e| e.node.starts_with("chain:")));
    assert!(r.chunks.iter().all(|c| c.depth_priors == 0));
    let err = median_centre_error(&scene, out.path());
    // A Sim(3) chain over strips tilts (the weakness the paper points out): loose bound.
    assert!(
        err < 5.0,
        "median centre error {err} m; edges {:?}",
        r.edges
    );
}

/// Fails every call for chunk 1 until switched on.
struct Flaky<'a> {
    inner: &'a dyn Predictor,
    healthy: AtomicBool,
}

impl Predictor for Flaky<'_> {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn capabilities(&self) -> Capabilities {
        self.inner.capabilities()
    }
    fn predict(&self, input: &ChunkInput) -> Result<ChunkPrediction, PredictError> {
        if input.chunk_id == 1 && !self.healthy.load(Ordering::SeqCst) {
            return Err(PredictError::Failed("simulated device error".into()));
        }
        self.inner.predict(input)
    }
}

#[test]
fn a_failed_chunk_is_reported_and_rerun_on_resume() {
    let (scene, plan) = load();
    let out = tempfile::tempdir().unwrap();
    let sim = SimulatedPredictor::new(&scene, Profile::anchored()).unwrap();
    let p = Flaky {
        inner: &sim,
        healthy: AtomicBool::new(false),
    };
    let r = run_default(&scene, &plan, &p, out.path(), OutputMode::Fresh);
    assert_eq!(r.counts.chunks_failed, 1);
    assert_eq!(r.failed_chunks[0].id, 1);
    assert!(r.failed_chunks[0]
        .error
        .as_deref()
        .unwrap()
        .contains("simulated device error"));
    assert_eq!(
        r.counts.cameras_written,
        60 - plan.chunks[1].core_views.len()
    );
    p.healthy.store(true, Ordering::SeqCst);
    let r = run_default(&scene, &plan, &p, out.path(), OutputMode::Resume);
    assert_eq!(r.counts.chunks_failed, 0);
    assert_eq!(r.counts.chunks_predicted, 1);
    assert_eq!(
        r.chunks
            .iter()
            .filter(|c| c.status == ChunkStatus::Resumed)
            .count(),
        plan.chunks.len() - 1
    );
    assert_eq!(r.counts.cameras_written, 60);
}

/// Level-synchronous propagation: a chunk takes depth priors only from chunks of earlier
/// levels, so running a level's chunks in parallel gives byte-identical outputs for any number
/// of workers; and the rule is not the sequential one (same-level chunks share no priors).
#[test]
fn level_synchronous_propagation_is_the_same_for_every_worker_count() {
    use geoff3d_slrf::run::levels::{propagation_levels, PropagationOrder};
    let (scene, plan) = load();
    let p = SimulatedPredictor::new(&scene, Profile::anchored()).unwrap();
    let levels = propagation_levels(&plan.chunks);
    assert!(
        levels.windows(2).any(|w| w[0] == w[1]),
        "some level holds several chunks: {levels:?}"
    );
    let mut s = RunSettings::with_align(geoff3d_slrf::run::AlignChoice::Ga, 5);
    s.propagation_order = PropagationOrder::Level;
    let outputs: Vec<_> = [1, 3]
        .into_iter()
        .map(|workers| {
            s.workers = workers;
            let dir = tempfile::tempdir().unwrap();
            let r = run(&scene, &plan, &p, &s, dir.path(), OutputMode::Fresh).unwrap();
            (r, files_of(dir.path()))
        })
        .collect();
    for ((name, x), (_, y)) in outputs[0].1.iter().zip(&outputs[1].1) {
        assert!(x == y, "{} differs between 1 and 3 workers", name.display());
    }
    // Depth priors: the first chunk none; a chunk only those of its views that chunks of
    // earlier levels predicted.
    let all: Vec<Vec<usize>> = plan.chunks.iter().map(|c| c.all_views()).collect();
    let level_report = &outputs[0].0;
    for (k, c) in level_report.chunks.iter().enumerate() {
        let earlier: std::collections::HashSet<usize> = (0..k)
            .filter(|&j| levels[j] < levels[k])
            .flat_map(|j| all[j].iter().copied())
            .collect();
        let expected = all[k].iter().filter(|v| earlier.contains(v)).count();
        assert_eq!(c.depth_priors, expected, "chunk {k} (level {})", levels[k]);
    }
    let sequential = tempfile::tempdir().unwrap();
    s.propagation_order = PropagationOrder::Sequential;
    s.workers = 1;
    let r = run(&scene, &plan, &p, &s, sequential.path(), OutputMode::Fresh).unwrap();
    let priors = |r: &RunReport| r.chunks.iter().map(|c| c.depth_priors).sum::<usize>();
    assert!(
        priors(&r) > priors(level_report),
        "sequential gives more priors"
    );
}

/// The staged run's task graph: a chunk depends on the chunks of earlier levels that share a
/// view with it, and on none without propagation (the priors are then all it reads).
#[test]
fn the_task_graph_follows_the_levels_and_the_shared_views() {
    use geoff3d_slrf::run::levels::{propagation_levels, PropagationOrder};
    let (scene, plan) = load();
    let p = SimulatedPredictor::new(&scene, Profile::anchored()).unwrap();
    let out = tempfile::tempdir().unwrap();
    let mut s = RunSettings::with_align(geoff3d_slrf::run::AlignChoice::Ga, 1);
    s.propagation_order = PropagationOrder::Level;
    fn req<'a>(
        scene: &'a Scene,
        plan: &'a Plan,
        p: &'a dyn Predictor,
        s: &'a RunSettings,
        out: &'a Path,
    ) -> RunRequest<'a> {
        RunRequest {
            scene,
            plan,
            predictor: p,
            settings: s,
            out,
            mode: OutputMode::Fresh,
            timings_before: vec![],
            report_extra: Default::default(),
            ortho_tasks: None,
        }
    }
    let dag = geoff3d_slrf::run::stage::dag(&req(&scene, &plan, &p, &s, out.path()));
    let levels = propagation_levels(&plan.chunks);
    assert_eq!(dag.levels, levels.last().unwrap() + 1);
    let views: Vec<Vec<usize>> = plan.chunks.iter().map(|c| c.all_views()).collect();
    for (k, c) in dag.chunks.iter().enumerate() {
        assert_eq!(c.level, levels[k]);
        let expected: Vec<usize> = (0..k)
            .filter(|&j| levels[j] < levels[k] && views[j].iter().any(|v| views[k].contains(v)))
            .collect();
        assert_eq!(c.depends_on, expected, "chunk {k}");
    }
    assert!(dag.chunks.iter().any(|c| !c.depends_on.is_empty()));
    let mut off = s.clone();
    off.propagation = false;
    let independent = geoff3d_slrf::run::stage::dag(&req(&scene, &plan, &p, &off, out.path()));
    assert!(independent.chunks.iter().all(|c| c.depends_on.is_empty()));
    // The sequential rule cannot be staged.
    let mut sequential = s.clone();
    sequential.propagation_order = PropagationOrder::Sequential;
    let e = geoff3d_slrf::run::stage::prepare(&req(&scene, &plan, &p, &sequential, out.path()))
        .unwrap_err();
    assert!(e.to_string().contains("--propagation-order level"), "{e}");
}

#[test]
fn a_resumed_run_takes_its_recorded_alignment_only_for_the_same_inputs() {
    let (scene, plan) = load();
    let p = SimulatedPredictor::new(&scene, Profile::anchored()).unwrap();
    let s = RunSettings::with_align(geoff3d_slrf::run::AlignChoice::Ga, 7);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path();
    let reused = |r: &RunReport| r.notes.iter().any(|n| n.contains("alignment taken from"));
    let first = run(&scene, &plan, &p, &s, out, OutputMode::Fresh).unwrap();
    assert!(!reused(&first), "{:?}", first.notes);
    let before = files_of(out);
    // Every chunk kept: the recorded alignment is taken, and gives the same bytes.
    std::fs::remove_file(out.join("points.ply")).unwrap();
    let again = run(&scene, &plan, &p, &s, out, OutputMode::Resume).unwrap();
    assert!(reused(&again), "{:?}", again.notes);
    assert!(
        files_of(out) == before,
        "outputs differ with the recorded alignment"
    );
    // Other edge estimator (not part of the chunks' fingerprint): aligned again.
    let mut other = s.clone();
    other.edge = geoff3d_slrf::align::estimate::Estimator::Sim3;
    let r = run(&scene, &plan, &p, &other, out, OutputMode::Resume).unwrap();
    assert!(!reused(&r), "{:?}", r.notes);
    // A moved translation prior: aligned again.
    let mut moved = scene.clone();
    let view = moved
        .views
        .iter_mut()
        .find(|v| v.translation_prior.is_some())
        .unwrap();
    view.translation_prior = view.translation_prior.map(|t| t + geoff3d_core::Vec3::x());
    let r = run(&moved, &plan, &p, &other, out, OutputMode::Resume).unwrap();
    assert!(!reused(&r), "{:?}", r.notes);
    // A damaged record is computed again: the first run's bytes.
    std::fs::write(out.join("chunks/aligned.json"), "{").unwrap();
    let r = run(&scene, &plan, &p, &s, out, OutputMode::Resume).unwrap();
    assert!(!reused(&r), "{:?}", r.notes);
    assert!(
        files_of(out) == before,
        "outputs differ after aligning again"
    );
}
