//! One training batch (SPEC-TRAIN §1–3): V views per sample drawn in [2, Vmax], as many samples
//! as `images_per_batch / V`, one resolution option for the batch, views chosen by a
//! covisibility random walk, the world augmentation, photometric jitter, and the priors.
//! Everything is drawn from the generator of (seed, step), so a batch depends on nothing else.

use super::augment::{ColorJitter, WorldAugmentation};
use super::priors::{jitter, sample_mask, sparsify, PriorSettings};
use super::scene::TrainingScene;
use super::view::{render, ViewAtResolution};
use crate::criterion::GroundTruth;
use crate::error::{Result, TrainError};
use crate::Stage;
use candle_core::{Device, Tensor};
use geoff3d_core::rng::{rng_for, Rng, Stage as RngStage};
use geoff3d_core::{Se3, Vec3};
use geoff3d_model::Inputs;
use rand::Rng as _;

/// The stream of training batches.
const BATCH_STREAM: RngStage = RngStage::Other(40);

/// Covisibility range of the next view in the random walk.
const COVISIBILITY_RANGE: (f32, f32) = (0.25, 1.0);

/// The (W, H) options at long side 224 and their aspect ratios (the 518 list is the same
/// ratios, SPEC-TRAIN §1).
const OPTIONS_224: [(u32, u32); 10] = [
    (224, 224),
    (224, 168),
    (224, 154),
    (224, 126),
    (224, 112),
    (224, 70),
    (168, 224),
    (154, 224),
    (126, 224),
    (112, 224),
];
const OPTIONS_518: [(u32, u32); 10] = [
    (518, 518),
    (518, 392),
    (518, 336),
    (518, 294),
    (518, 252),
    (518, 168),
    (392, 518),
    (336, 518),
    (294, 518),
    (252, 518),
];

/// How batches are made.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleSettings {
    pub stage: Stage,
    /// Vmax: 12 in stage 1, 8 in stage 2.
    pub max_views: usize,
    /// Images per batch (samples = max(1, ⌊images/V⌋)): 12 / 8.
    pub images_per_batch: usize,
    /// Long side of the images: 224 / 518 (or a reduced multiple of the patch size).
    pub long_side: u32,
    pub patch: u32,
    pub priors: PriorSettings,
    /// Benchmarks: exactly this many views per sample, instead of a draw in [2, Vmax].
    pub fixed_views: Option<usize>,
    /// Benchmarks: this (W, H) instead of a draw among the options.
    pub fixed_resolution: Option<(u32, u32)>,
}

impl SampleSettings {
    pub fn for_stage(stage: Stage) -> Self {
        match stage {
            Stage::One => Self {
                stage,
                max_views: 12,
                images_per_batch: 12,
                long_side: 224,
                patch: 14,
                priors: PriorSettings::stage1(),
                fixed_views: None,
                fixed_resolution: None,
            },
            Stage::Two => Self {
                stage,
                max_views: 8,
                images_per_batch: 8,
                long_side: 518,
                patch: 14,
                priors: PriorSettings::stage2(),
                fixed_views: None,
                fixed_resolution: None,
            },
        }
    }

    /// The ten (W, H) options: the authors' lists at 224 and 518, or those ratios at another
    /// long side, each side rounded to a multiple of the patch size (at least two patches).
    pub fn resolutions(&self) -> Vec<(u32, u32)> {
        match self.long_side {
            224 => OPTIONS_224.to_vec(),
            518 => OPTIONS_518.to_vec(),
            side => {
                let p = self.patch as f64;
                let round =
                    |x: u32| ((x as f64 * side as f64 / 224.0 / p).round().max(2.0) * p) as u32;
                OPTIONS_224
                    .iter()
                    .map(|&(w, h)| (round(w), round(h)))
                    .collect()
            }
        }
    }
}

/// A batch: the criterion's ground truth and the network's inputs.
#[derive(Debug)]
pub struct Batch {
    pub gt: GroundTruth,
    pub inputs: Inputs,
    pub samples: usize,
    pub views: usize,
    pub width: u32,
    pub height: u32,
}

/// The covisibility random walk: from a random start, each next view is drawn among the unused
/// views whose covisibility with the last one is in [0.25, 1]; failing that, with any chosen
/// view; failing that, among all unused views.
pub fn select_views(rng: &mut Rng, scene: &TrainingScene, count: usize) -> Vec<usize> {
    let n = scene.views.len();
    let mut chosen = vec![rng.gen_range(0..n)];
    let in_range = |c: f32| c >= COVISIBILITY_RANGE.0 && c <= COVISIBILITY_RANGE.1;
    while chosen.len() < count.min(n) {
        let unused: Vec<usize> = (0..n).filter(|v| !chosen.contains(v)).collect();
        let last = *chosen.last().expect("a start view");
        let mut candidates: Vec<usize> = unused
            .iter()
            .copied()
            .filter(|&v| in_range(scene.covisibility(last, v)))
            .collect();
        if candidates.is_empty() {
            candidates = unused
                .iter()
                .copied()
                .filter(|&v| chosen.iter().any(|&c| in_range(scene.covisibility(c, v))))
                .collect();
        }
        if candidates.is_empty() {
            candidates = unused;
        }
        chosen.push(candidates[rng.gen_range(0..candidates.len())]);
    }
    chosen
}

/// x y z w of a rotation matrix.
fn quaternion(r: &geoff3d_core::Mat3) -> [f64; 4] {
    let q = nalgebra::UnitQuaternion::from_matrix(r);
    [q.i, q.j, q.k, q.w]
}

/// Per-view ground truth in the flat layouts of [`GroundTruth`].
#[derive(Default)]
struct Flat {
    pts3d: Vec<f32>,
    pts3d_cam: Vec<f32>,
    rays: Vec<f32>,
    pose: Vec<f32>,
    quats: Vec<f32>,
    trans: Vec<f32>,
    mask: Vec<f32>,
    images: Vec<f32>,
    intrinsics: Vec<f32>,
    depths: Vec<f32>,
    rotations: Vec<f32>,
}

/// Appends one (augmented) view to the flat buffers.
fn push_view(flat: &mut Flat, view: &ViewAtResolution, pose: &Se3, scale: f64) {
    let (w, h) = (view.k.width, view.k.height);
    for v in 0..h {
        for u in 0..w {
            let z = view.depth[(v * w + u) as usize] as f64 * scale;
            let ray = view.k.pixel_ray(u, v);
            let local = if z > 0.0 { ray * z } else { Vec3::zeros() };
            let world = pose.apply(&local);
            let unit = ray.normalize();
            flat.pts3d_cam.extend(local.iter().map(|&x| x as f32));
            flat.pts3d.extend(world.iter().map(|&x| x as f32));
            flat.rays.extend(unit.iter().map(|&x| x as f32));
            flat.mask.push(if z > 0.0 { 1.0 } else { 0.0 });
            flat.depths.push(z as f32);
        }
    }
    let m = pose.to_matrix4();
    flat.pose.extend((0..16).map(|i| m[(i / 4, i % 4)] as f32));
    flat.quats
        .extend(quaternion(&pose.r).iter().map(|&x| x as f32));
    flat.trans.extend(pose.t.iter().map(|&x| x as f32));
    flat.rotations
        .extend((0..9).map(|i| pose.r[(i / 3, i % 3)] as f32));
    let k = view.k.k();
    flat.intrinsics
        .extend((0..9).map(|i| k[(i / 3, i % 3)] as f32));
    flat.images.extend_from_slice(&view.rgb);
}

/// Makes batch `step` of the run with `seed` from `scenes`.
pub fn make_batch(
    scenes: &[TrainingScene],
    settings: &SampleSettings,
    seed: u64,
    step: u64,
    device: &Device,
) -> Result<Batch> {
    let mut rng = rng_for(seed, BATCH_STREAM, step);
    let largest = scenes.iter().map(|s| s.views.len()).max().unwrap_or(0);
    if largest < 2 {
        return Err(TrainError::Inconsistent(
            "no scene with two views to sample".into(),
        ));
    }
    let drawn_views = rng.gen_range(2..=settings.max_views.max(2));
    let views = settings
        .fixed_views
        .unwrap_or(drawn_views)
        .clamp(2, largest);
    let samples = (settings.images_per_batch / views).max(1);
    let options = settings.resolutions();
    let drawn = options[rng.gen_range(0..options.len())];
    let (width, height) = settings.fixed_resolution.unwrap_or(drawn);
    let eligible: Vec<&TrainingScene> = scenes.iter().filter(|s| s.views.len() >= views).collect();
    let mut flat = Flat::default();
    let mut synthetic = Vec::with_capacity(samples);
    for _ in 0..samples {
        let scene = eligible[rng.gen_range(0..eligible.len())];
        synthetic.push(scene.synthetic);
        let chosen = select_views(&mut rng, scene, views);
        let rendered: Vec<ViewAtResolution> = chosen
            .iter()
            .map(|&i| render(&scene.views[i], width, height))
            .collect::<Result<_>>()?;
        let poses: Vec<Se3> = rendered.iter().map(|r| r.c2w).collect();
        let aug = WorldAugmentation::draw(&mut rng, &poses);
        // Stage 2 jitters all views of a sample alike, stage 1 each view on its own.
        let per_sample = (settings.stage == Stage::Two).then(|| ColorJitter::draw(&mut rng));
        for mut view in rendered {
            let jitter = per_sample.unwrap_or_else(|| ColorJitter::draw(&mut rng));
            jitter.apply(&mut view.rgb, width as usize, height as usize);
            let pose = aug.pose(&view.c2w);
            push_view(&mut flat, &view, &pose, aug.scale);
        }
    }
    // Priors, in the reference's order of draws: sparsify, jitter, then the four masks.
    let mut depth_prior = flat.depths.clone();
    if rng.gen::<f64>() < settings.priors.sparse_prob {
        sparsify(
            &mut rng,
            &mut depth_prior,
            samples,
            views,
            settings.priors.sparse_removal,
        );
    }
    let mut translation_prior = flat.trans.clone();
    if let Some(j) = &settings.priors.jitter {
        for b in 0..samples {
            let row = &mut translation_prior[b * views * 3..(b + 1) * views * 3];
            let centres: Vec<Vec3> = row
                .chunks(3)
                .map(|c| Vec3::new(c[0] as f64, c[1] as f64, c[2] as f64))
                .collect();
            for (slot, c) in row.chunks_mut(3).zip(jitter(&mut rng, &centres, j)) {
                slot.copy_from_slice(&[c.x as f32, c.y as f32, c.z as f32]);
            }
        }
    }
    let p = &settings.priors;
    let mask_translation = sample_mask(&mut rng, samples, views, p.translation_prob, true);
    let mask_ray = sample_mask(&mut rng, samples, views, p.ray_prob, false);
    let mask_depth = sample_mask(&mut rng, samples, views, p.depth_prob, false);
    let mask_rotation = sample_mask(&mut rng, samples, views, p.rotation_prob, true);

    let (b, n, h, w) = (samples, views, height as usize, width as usize);
    let t = |data: Vec<f32>, shape: &[usize]| Tensor::from_vec(data, shape, device);
    let synthetic_flags: Vec<u8> = synthetic
        .iter()
        .flat_map(|&s| std::iter::repeat_n(s as u8, n))
        .collect();
    let mut named = std::collections::HashMap::new();
    named.insert("gt.pts3d".to_string(), t(flat.pts3d, &[b, n, h, w, 3])?);
    named.insert(
        "gt.pts3d_cam".to_string(),
        t(flat.pts3d_cam, &[b, n, h, w, 3])?,
    );
    named.insert(
        "gt.ray_directions_cam".to_string(),
        t(flat.rays, &[b, n, h, w, 3])?,
    );
    named.insert("gt.camera_pose".to_string(), t(flat.pose, &[b, n, 4, 4])?);
    named.insert(
        "gt.camera_pose_quats".to_string(),
        t(flat.quats, &[b, n, 4])?,
    );
    named.insert(
        "gt.camera_pose_trans".to_string(),
        t(flat.trans, &[b, n, 3])?,
    );
    named.insert(
        "gt.valid_mask".to_string(),
        t(flat.mask, &[b, n, h, w])?.to_dtype(candle_core::DType::U8)?,
    );
    named.insert(
        "gt.is_synthetic".to_string(),
        Tensor::from_vec(synthetic_flags, (b, n), device)?,
    );
    let gt = GroundTruth::from_named(&named)?;
    let inputs = Inputs {
        imgs: t(flat.images, &[b, n, 3, h, w])?,
        intrinsics: Some(t(flat.intrinsics, &[b, n, 3, 3])?),
        depths: Some(t(depth_prior, &[b, n, h, w])?),
        poses_c2w: None,
        world_translations: Some(t(translation_prior, &[b, n, 3])?),
        world_rotations: Some(t(flat.rotations, &[b, n, 3, 3])?),
        mask_depth: Some(mask_depth),
        mask_ray: Some(mask_ray),
        mask_pose: None,
        mask_world_translation: Some(mask_translation),
        mask_world_rotation: Some(mask_rotation),
    };
    Ok(Batch {
        gt,
        inputs,
        samples,
        views,
        width,
        height,
    })
}
