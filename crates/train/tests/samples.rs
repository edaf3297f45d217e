//! Training batches from a simulated scene: shapes, the ground truth's own consistency (world
//! points = pose · camera points), the prior masks' minimum, and determinism per (seed, step).

use candle_core::{Device, Tensor};
use geoff3d_synth::generate::{Preset, SynthOptions};
use geoff3d_train::samples::{make_batch, SampleSettings, TrainingScene};
use geoff3d_train::Stage;

fn scene(dir: &std::path::Path) -> TrainingScene {
    let mut options = SynthOptions::new(Preset::Block, 4);
    options.views = Some(16);
    options.width = 96;
    options.height = 72;
    geoff3d_synth::scene_writer::generate_scene(&options, dir, &|_| {}, &|| {}).unwrap();
    TrainingScene::load(dir).unwrap()
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

#[test]
fn batches_are_consistent_and_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scene(dir.path());
    assert_eq!(scene.views.len(), 16);
    assert!(scene.synthetic);
    // Neighbours along a strip overlap; the walk finds views in the covisibility range.
    let best: f32 = (1..16)
        .map(|j| scene.covisibility(0, j))
        .fold(0.0, f32::max);
    assert!(best > 0.25, "covisibility of view 0: {best}");

    let mut settings = SampleSettings::for_stage(Stage::One);
    settings.long_side = 56;
    settings.max_views = 4;
    settings.images_per_batch = 4;
    let scenes = vec![scene];
    for step in 0..6 {
        let batch = make_batch(&scenes, &settings, 9, step, &Device::Cpu).unwrap();
        let (b, n, h, w) = (
            batch.samples,
            batch.views,
            batch.height as usize,
            batch.width as usize,
        );
        assert!((2..=4).contains(&n) && b == (4 / n).max(1));
        assert!(settings
            .resolutions()
            .contains(&(batch.width, batch.height)));
        assert_eq!(batch.inputs.imgs.dims(), &[b, n, 3, h, w]);
        let mask = batch.inputs.mask_world_translation.as_ref().unwrap();
        assert!(mask.iter().all(|&m| m), "stage 1: every translation prior");
        let rot = batch.inputs.mask_world_rotation.as_ref().unwrap();
        for s in 0..b {
            assert!(rot[s * n..(s + 1) * n].iter().filter(|&&m| m).count() >= n.min(3));
        }
        // World points = R·camera points + t for valid pixels.
        let pts = values(&batch.gt.pts3d);
        let cam = values(&batch.gt.pts3d_cam);
        let pose = values(&batch.gt.camera_pose);
        let valid = &batch.gt.mask_host;
        let px = h * w;
        for view in 0..b * n {
            let m = &pose[view * 16..view * 16 + 16];
            // Poses stay rotations after the augmentation.
            let r = nalgebra::Matrix3::from_fn(|i, j| m[i * 4 + j] as f64);
            assert!((r.transpose() * r - nalgebra::Matrix3::identity()).norm() < 1e-5);
            for p in (0..px).step_by(7) {
                let i = view * px + p;
                if !valid[i] {
                    continue;
                }
                for row in 0..3 {
                    let want = (0..3).map(|c| m[row * 4 + c] * cam[3 * i + c]).sum::<f32>()
                        + m[row * 4 + 3];
                    assert!((pts[3 * i + row] - want).abs() < 1e-3 * want.abs().max(1.0));
                }
            }
        }
        let again = make_batch(&scenes, &settings, 9, step, &Device::Cpu).unwrap();
        assert_eq!(values(&batch.inputs.imgs), values(&again.inputs.imgs));
        assert_eq!(values(&batch.gt.pts3d), values(&again.gt.pts3d));
        assert_eq!(
            values(batch.inputs.depths.as_ref().unwrap()),
            values(again.inputs.depths.as_ref().unwrap())
        );
    }
    let other = make_batch(&scenes, &settings, 10, 0, &Device::Cpu).unwrap();
    let first = make_batch(&scenes, &settings, 9, 0, &Device::Cpu).unwrap();
    assert_ne!(values(&other.gt.pts3d), values(&first.gt.pts3d));
}

#[test]
fn a_scene_without_depth_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("cams")).unwrap();
    let err = TrainingScene::load(dir.path()).unwrap_err().to_string();
    assert!(err.contains("0 usable views"), "{err}");
    let err = TrainingScene::load(&dir.path().join("absent"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("absent") && err.contains("cams"), "{err}");
}
