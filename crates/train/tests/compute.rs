//! How a micro-step computes must not change what it computes: gradient checkpointing gives the
//! plain step's loss and gradients exactly; bf16 autocast gives a loss and gradients close to
//! f32's (not equal: the products are rounded).
//! On the small trained network's architecture, both stages.

use candle_core::{Device, Tensor};
use geoff3d_model::{ModelConfig, Precision};
use geoff3d_synth::generate::{Preset, SynthOptions};
use geoff3d_train::criterion::Criterion;
use geoff3d_train::samples::{make_batch, Batch, SampleSettings, TrainingScene};
use geoff3d_train::trainer::{initial_params, micro_step, Compute, Init, MicroStep};
use geoff3d_train::Stage;

fn small_config() -> ModelConfig {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../models/geoff3d-small/config.json"
    );
    ModelConfig::from_preset_or_file(path).unwrap()
}

fn batch(stage: Stage, dir: &std::path::Path) -> Batch {
    let mut options = SynthOptions::new(Preset::Block, 11);
    options.views = Some(12);
    options.width = 96;
    options.height = 72;
    geoff3d_synth::scene_writer::generate_scene(&options, dir, &|_| {}, &|| {}).unwrap();
    let scene = TrainingScene::load(dir).unwrap();
    let mut settings = SampleSettings::for_stage(stage);
    settings.fixed_views = Some(3);
    settings.images_per_batch = 6;
    settings.fixed_resolution = Some((56, 42));
    make_batch(&[scene], &settings, 5, 0, &Device::Cpu).unwrap()
}

fn step(stage: Stage, batch: &Batch, compute: Compute) -> (MicroStep, Vec<String>) {
    let cfg = small_config();
    let (mut params, _) =
        initial_params(&cfg, &Init::Constructor { seed: 3 }, &Device::Cpu).unwrap();
    let names = params.vars().iter().map(|(n, _)| n.clone()).collect();
    let criterion = Criterion::for_stage(stage);
    let s = micro_step(
        &cfg,
        &mut params,
        &criterion,
        batch,
        1,
        compute,
        &Device::Cpu,
    )
    .unwrap();
    (s, names)
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

fn max_abs(v: &[f32]) -> f32 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

#[test]
fn gradient_checkpointing_changes_memory_not_results() {
    for stage in [Stage::One, Stage::Two] {
        let dir = tempfile::tempdir().unwrap();
        let batch = batch(stage, dir.path());
        let (plain, names) = step(stage, &batch, Compute::default());
        let (recomputed, _) = step(
            stage,
            &batch,
            Compute {
                gradient_checkpointing: true,
                ..Compute::default()
            },
        );
        // The forward pass runs the same operations on the same values: the loss is equal
        // bit for bit.
        assert_eq!(plain.total, recomputed.total, "{stage:?}");
        assert_eq!(plain.terms, recomputed.terms, "{stage:?}");
        let (mut block_tensors, mut with_gradient) = (0, 0);
        for ((name, a), b) in names.iter().zip(&plain.grads).zip(&recomputed.grads) {
            let (a, b) = (values(a), values(b));
            let scale = max_abs(&a);
            let worst = a
                .iter()
                .zip(&b)
                .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
            // The recomputation runs each block's operations in the same order on the same
            // values. What can differ is the order in which candle's backward pass sums three
            // or more gradient contributions into one tensor (a convolution's replicate
            // padding reads its input three times): the visiting order follows the graph
            // around the block, which is the whole network without checkpointing and the block
            // alone with it. Measured: at most 8.9e-7 of the tensor's largest gradient (both
            // stages), a few f32 roundings; a wrong recomputation would be off by the gradient itself.
            assert!(
                worst <= 1e-5 * scale,
                "{stage:?} {name}: checkpointed gradient off by {worst:e} (max |g| {scale:e})"
            );
            // The blocks' parameters get their gradients from the recomputation only (the
            // confidence decoder's get none: no term reads the confidence).
            let block = name.contains(".blocks.") || name.starts_with("decoder.");
            if block && !name.starts_with("conf_decoder.") {
                block_tensors += 1;
                // Exactly the plain step's blocks have a gradient (a batch without depth
                // priors leaves the depth encoder without one, in both).
                assert_eq!(scale > 0.0, max_abs(&b) > 0.0, "{stage:?} {name}");
                if scale > 0.0 {
                    with_gradient += 1;
                }
            }
        }
        assert!(
            block_tensors > 20 && with_gradient * 2 > block_tensors,
            "{stage:?}: {with_gradient} of {block_tensors} block tensors have a gradient"
        );
    }
}

#[test]
fn bf16_autocast_is_close_to_f32_and_not_equal() {
    let stage = Stage::Two;
    let dir = tempfile::tempdir().unwrap();
    let batch = batch(stage, dir.path());
    let (f32_step, _) = step(stage, &batch, Compute::default());
    let (bf16_step, _) = step(
        stage,
        &batch,
        Compute {
            dtype: Precision::Bf16,
            ..Compute::default()
        },
    );
    let relative = (bf16_step.total - f32_step.total).abs() / f32_step.total.abs();
    assert!(bf16_step.total != f32_step.total, "bf16 rounded nothing");
    // Measured: 2.4e-4 relative, cosine 0.994 (stage 2, this batch).
    assert!(
        relative < 5e-3,
        "bf16 loss {} vs f32 {}",
        bf16_step.total,
        f32_step.total
    );
    let (mut dot, mut na, mut nb) = (0f64, 0f64, 0f64);
    for (a, b) in f32_step.grads.iter().zip(&bf16_step.grads) {
        for (x, y) in values(a).iter().zip(values(b)) {
            dot += *x as f64 * y as f64;
            na += (*x as f64).powi(2);
            nb += (y as f64).powi(2);
        }
    }
    let cosine = dot / (na.sqrt() * nb.sqrt());
    println!("bf16: loss {relative:e} relative to f32, gradient cosine {cosine}");
    assert!(
        cosine > 0.98,
        "gradient direction under bf16: cosine {cosine}"
    );
}
