//! The training loop (SPEC-TRAIN §5–6): batches → GeoFF3D forward → criterion → backward,
//! gradients accumulated over micro-batches, clipped, AdamW with per-module learning rates on
//! the warm-up + cosine schedule; checkpoints and `log.jsonl` in the run directory; `--resume`
//! continues exactly where the last checkpoint was (every batch is a function of (seed, index),
//! the moments and weights are stored exactly).

pub mod checkpoint;
pub mod log;

use crate::criterion::{Criterion, NetworkOutputs};
use crate::error::{Result, TrainError};
use crate::init::{CheckpointOrConstructor, ConstructorInit};
use crate::optim::{clip_global_norm, learning_rate, AdamW, AdamWSettings, ParamGroups};
use crate::samples::{make_batch, SampleSettings, TrainingScene};
use crate::Stage;
use candle_core::{Device, Tensor};
use geoff3d_model::params::{CheckpointSource, Params, TrainableParams, WeightFile};
use geoff3d_model::precision::Precision;
use geoff3d_model::recompute::RecomputedGrads;
use geoff3d_model::{ModelConfig, Network, Trace, Variant};
use log::StepLog;
use serde::{Deserialize, Serialize};
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// Files of a run directory besides the checkpoint's.
pub const LOG_FILE: &str = "log.jsonl";
pub const CONFIG_FILE: &str = "config.json";
/// The reference stops when the back-propagated loss exceeds this (`max_loss_value`).
const MAX_LOSS: f64 = 1000.0;
/// Global gradient-norm limit.
const CLIP_NORM: f64 = 1.0;

/// Where the weights start.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub enum Init {
    /// A Pi3X or GeoFF3D checkpoint; parameters it lacks take the constructor's values.
    Checkpoint(PathBuf),
    /// The constructor's initialisation with this seed.
    Constructor { seed: u64 },
}

/// Everything that defines a run (written to `config.json`; a resumed run must match it).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TrainConfig {
    pub stage: u8,
    pub data: Vec<PathBuf>,
    pub model: serde_json::Value,
    pub init: Init,
    pub steps: u64,
    pub accumulation: usize,
    pub seed: u64,
    /// Peak learning rate of the default group (the others keep their ratios to it).
    pub lr: f64,
    /// Warm-up as a share of the run.
    pub warmup: f64,
    pub long_side: u32,
    pub max_views: usize,
    pub images_per_batch: usize,
    /// Write a checkpoint every this many steps (and at the end).
    pub checkpoint_every: u64,
    /// Every module at `lr` instead of the stage's per-module rates (which are made for a
    /// pretrained Pi3X and would all but freeze a network trained from scratch).
    #[serde(default)]
    pub uniform_lr: bool,
    /// How each micro-step computes (number format, gradient checkpointing).
    #[serde(default)]
    pub compute: Compute,
}

/// How a micro-step computes, without changing what: the number format of the network's
/// matrix products (the reference trains under bf16 autocast on CUDA; the criterion always
/// runs in f32) and gradient checkpointing of the transformer blocks and the conv heads (less
/// memory, about a third more arithmetic; the same loss bit for bit, the same gradients to a
/// few f32 roundings).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Compute {
    #[serde(default)]
    pub dtype: Precision,
    #[serde(default)]
    pub gradient_checkpointing: bool,
}

impl TrainConfig {
    /// The authors' settings for a stage, for `data` and `model`: accumulation 24 / 16,
    /// warm-up 2 of 80 / 2 of 10 epochs, lr 1e-5 / 5e-6, Vmax and images per batch 12 / 8.
    pub fn for_stage(
        stage: Stage,
        data: Vec<PathBuf>,
        model: &ModelConfig,
        init: Init,
    ) -> Result<Self> {
        let sample = SampleSettings::for_stage(stage);
        let (accumulation, warmup, lr) = match stage {
            Stage::One => (24, 2.0 / 80.0, 1e-5),
            Stage::Two => (16, 2.0 / 10.0, 5e-6),
        };
        Ok(Self {
            stage: match stage {
                Stage::One => 1,
                Stage::Two => 2,
            },
            data,
            model: serde_json::to_value(model)
                .map_err(|e| TrainError::Inconsistent(e.to_string()))?,
            init,
            steps: 1000,
            accumulation,
            seed: 0,
            lr,
            warmup,
            long_side: sample.long_side,
            max_views: sample.max_views,
            images_per_batch: sample.images_per_batch,
            checkpoint_every: 50,
            uniform_lr: false,
            compute: Compute::default(),
        })
    }

    fn stage(&self) -> Result<Stage> {
        Stage::from_number(self.stage)
            .ok_or_else(|| TrainError::Inconsistent(format!("stage {}", self.stage)))
    }

    fn model_config(&self) -> Result<ModelConfig> {
        let cfg: ModelConfig = serde_json::from_value(self.model.clone())
            .map_err(|e| TrainError::Inconsistent(format!("model config: {e}")))?;
        if cfg.variant() != Variant::Geoff3d {
            return Err(TrainError::Inconsistent(format!(
                "the model config describes {}; training needs a GeoFF3D config",
                cfg.variant().name()
            )));
        }
        Ok(cfg)
    }
}

/// What the caller hears after every optimiser step.
pub trait Progress {
    fn step(&mut self, record: &StepLog, total: u64);
}

/// A run's result.
#[derive(Debug)]
pub struct Trained {
    /// The step the invocation started from (0 for a fresh run).
    pub start: u64,
    pub last: Option<StepLog>,
    /// Parameters not found in the `--init` checkpoint (constructor values used).
    pub initialised_from_constructor: Vec<String>,
    pub parameters: usize,
}

fn data_error(path: &Path, reason: impl std::fmt::Display) -> TrainError {
    TrainError::Data {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

/// The trainable parameters at the start of a fresh run, with the names `init` lacked.
pub fn initial_params(
    cfg: &ModelConfig,
    init: &Init,
    device: &Device,
) -> Result<(TrainableParams, Vec<String>)> {
    match init {
        Init::Constructor { seed } => {
            let mut src = ConstructorInit {
                seed: *seed,
                device: device.clone(),
            };
            let mut making = TrainableParams::initialise(&mut src);
            Network::load(cfg, &mut Params::new(&mut making), device)?;
            Ok((making.finish(), Vec::new()))
        }
        Init::Checkpoint(path) => {
            let file = WeightFile::open(path)?;
            let mut src = CheckpointOrConstructor {
                checkpoint: CheckpointSource::new(&file, device),
                file: &file,
                fallback: ConstructorInit {
                    seed: 0,
                    device: device.clone(),
                },
                missing: Vec::new(),
            };
            let mut making = TrainableParams::initialise(&mut src);
            Network::load(cfg, &mut Params::new(&mut making), device)?;
            let params = making.finish();
            Ok((params, src.missing))
        }
    }
}

/// Trains as `config` says into `out` (made if absent), or continues it with `resume`;
/// `stop_after` ends this invocation after that many steps (a preemptible job's share; the
/// run continues with `resume`, as if never stopped, after a checkpoint written there).
pub fn train(
    config: &TrainConfig,
    out: &Path,
    resume: bool,
    stop_after: Option<u64>,
    device: &Device,
    progress: &mut dyn Progress,
) -> Result<Trained> {
    let stage = config.stage()?;
    let cfg = config.model_config()?;
    std::fs::create_dir_all(out).map_err(|e| data_error(out, e))?;
    let config_path = out.join(CONFIG_FILE);
    if resume {
        let text = std::fs::read_to_string(&config_path)
            .map_err(|e| data_error(&config_path, format!("cannot resume: {e}")))?;
        let saved: TrainConfig = serde_json::from_str(&text)
            .map_err(|e| data_error(&config_path, format!("not a training config: {e}")))?;
        if &saved != config {
            return Err(data_error(
                &config_path,
                "the run was started with other settings; resume with the same flags",
            ));
        }
    } else {
        if out.join(checkpoint::STATE_FILE).exists() {
            return Err(data_error(out, "holds a training run already; pass --resume to continue it or choose another --out"));
        }
        let text = serde_json::to_string_pretty(config).map_err(|e| data_error(&config_path, e))?;
        std::fs::write(&config_path, text).map_err(|e| data_error(&config_path, e))?;
    }

    let scenes: Vec<TrainingScene> = config
        .data
        .iter()
        .map(|d| TrainingScene::load(d))
        .collect::<Result<_>>()?;
    let mut sample = SampleSettings::for_stage(stage);
    sample.long_side = config.long_side;
    sample.max_views = config.max_views;
    sample.images_per_batch = config.images_per_batch;
    sample.patch = cfg.encoder.patch_size as u32;

    let groups = if config.uniform_lr {
        ParamGroups::uniform(config.lr, config.lr * 5e-3)
    } else {
        ParamGroups::for_stage(stage).scaled_to(config.lr)
    };
    let (mut params, from_constructor, mut adamw, start) = if resume {
        let saved = checkpoint::load(out, device)?;
        let (params, missing) =
            initial_params(&cfg, &Init::Checkpoint(saved.weights.clone()), device)?;
        // A resumed run continues its own weights: none may come from the constructor.
        if let Some(first) = missing.first() {
            return Err(data_error(
                &saved.weights,
                format!(
                    "cannot resume: {} parameters missing or mis-shaped (first: {first})",
                    missing.len()
                ),
            ));
        }
        let moments = params
            .vars()
            .iter()
            .map(|(name, _)| {
                saved.moments.get(name).cloned().ok_or_else(|| {
                    data_error(
                        &out.join(checkpoint::OPTIMIZER_FILE),
                        format!("no moments for {name}"),
                    )
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let adamw = AdamW {
            settings: AdamWSettings::default(),
            step: saved.state.adamw_step,
            moments,
        };
        (params, Vec::new(), adamw, saved.state.step)
    } else {
        let (params, missing) = initial_params(&cfg, &config.init, device)?;
        if matches!(config.init, Init::Constructor { .. }) {
            checkpoint::save_weights(
                &out.join(checkpoint::INITIAL_WEIGHTS_FILE),
                &params.named_tensors(),
            )?;
        }
        let vars: Vec<&candle_core::Var> = params.vars().iter().map(|(_, v)| v).collect();
        let adamw = AdamW::new(&vars, AdamWSettings::default())?;
        (params, missing, adamw, 0)
    };
    let log_path = out.join(LOG_FILE);
    let previous = std::fs::read_to_string(&log_path).unwrap_or_default();
    std::fs::write(&log_path, log::truncate_after(&previous, start))
        .map_err(|e| data_error(&log_path, e))?;

    let names: Vec<String> = params.vars().iter().map(|(n, _)| n.clone()).collect();
    let decay: Vec<f64> = params
        .vars()
        .iter()
        .map(|(n, v)| groups.weight_decay_of(n, v.rank()))
        .collect();
    let criterion = Criterion::for_stage(stage);
    let mut last = None;
    let end = stop_after.map_or(config.steps, |n| config.steps.min(start + n));
    for step in start..end {
        let started = std::time::Instant::now();
        let mut sums: Option<Vec<Tensor>> = None;
        let mut totals = [0f64; 5];
        let (mut views, mut samples) = (0, 0);
        for micro in 0..config.accumulation {
            let index = step * config.accumulation as u64 + micro as u64;
            let batch = make_batch(&scenes, &sample, config.seed, index, device)?;
            let micro_step = micro_step(
                &cfg,
                &mut params,
                &criterion,
                &batch,
                config.accumulation,
                config.compute,
                device,
            )
            .map_err(|e| match e {
                TrainError::Inconsistent(m) => {
                    TrainError::Inconsistent(format!("step {} (batch {index}): {m}", step + 1))
                }
                other => other,
            })?;
            totals[0] += micro_step.total;
            for (k, t) in micro_step.terms.iter().enumerate() {
                totals[k + 1] += t;
            }
            let current = micro_step.grads;
            sums = Some(match sums {
                None => current,
                Some(acc) => acc
                    .iter()
                    .zip(&current)
                    .map(|(a, g)| a + g)
                    .collect::<candle_core::Result<_>>()?,
            });
            views = batch.views;
            samples = batch.samples;
        }
        let mut grads = sums.expect("accumulation ≥ 1");
        let grad_norm = clip_global_norm(&mut grads, CLIP_NORM)?;
        let progress_at = step as f64 / config.steps as f64;
        let lr: Vec<f64> = names
            .iter()
            .map(|n| {
                let g = groups.group_of(n);
                learning_rate(g.lr, g.min_lr, progress_at, config.warmup)
            })
            .collect();
        let vars: Vec<&candle_core::Var> = params.vars().iter().map(|(_, v)| v).collect();
        adamw.update(&vars, &grads, &lr, &decay)?;
        let a = config.accumulation as f64;
        let record = StepLog {
            step: step + 1,
            lr: learning_rate(
                config.lr,
                groups.group_of("").min_lr,
                progress_at,
                config.warmup,
            ),
            loss: totals[0] / a,
            factored_geometry: totals[1] / a,
            world_points: totals[2] / a,
            world_pose: totals[3] / a,
            gravity: totals[4] / a,
            grad_norm,
            views,
            samples,
            seconds: started.elapsed().as_secs_f64(),
        };
        let mut log = std::fs::OpenOptions::new()
            .append(true)
            .open(&log_path)
            .map_err(|e| data_error(&log_path, e))?;
        let line = serde_json::to_string(&record).map_err(|e| data_error(&log_path, e))?;
        writeln!(log, "{line}").map_err(|e| data_error(&log_path, e))?;
        if (step + 1) % config.checkpoint_every == 0 || step + 1 == end {
            save_checkpoint(out, &params, &adamw, step + 1)?;
        }
        progress.step(&record, config.steps);
        last = Some(record);
    }
    Ok(Trained {
        start,
        last,
        initialised_from_constructor: from_constructor,
        parameters: params.value_count(),
    })
}

/// One micro-batch's contribution to a step.
pub struct MicroStep {
    /// ∂(loss·2/V ÷ accumulation)/∂parameter, detached, in the parameters' order.
    pub grads: Vec<Tensor>,
    /// The criterion's total and its four unweighted terms.
    pub total: f64,
    pub terms: [f64; 4],
    /// Seconds of the forward pass with the criterion, and of the backward pass.
    pub forward_seconds: f64,
    pub backward_seconds: f64,
}

/// Forward of `batch` through the network built from `params`, the criterion, and its
/// backward pass (scaled by 2/V and ÷ `accumulation`). Refuses a loss the reference would stop
/// on (non-finite, or above 1000 after the 2/V scaling).
pub fn micro_step(
    cfg: &ModelConfig,
    params: &mut TrainableParams,
    criterion: &Criterion,
    batch: &crate::samples::Batch,
    accumulation: usize,
    compute: Compute,
    device: &Device,
) -> Result<MicroStep> {
    let started = std::time::Instant::now();
    let recomputed = compute
        .gradient_checkpointing
        .then(|| RecomputedGrads::for_params(params.vars().iter().map(|(_, v)| v.as_tensor())));
    let mut net = Network::load(
        cfg,
        &mut Params::with_precision(params, compute.dtype),
        device,
    )?;
    if let Some(sink) = &recomputed {
        net.recompute_blocks(sink);
    }
    let out = net.forward(&batch.inputs, &mut Trace::off())?;
    let take = |k: &str| {
        out.get(k)
            .cloned()
            .ok_or_else(|| TrainError::Inconsistent(format!("the network gave no `{k}`")))
    };
    let network = NetworkOutputs {
        points: take("points")?,
        local_points: take("local_points")?,
        camera_poses: take("camera_poses")?,
    };
    let report = criterion.evaluate(&batch.gt, &network.to_predictions()?)?;
    let scaled = crate::criterion::scale_by_views(&report.total, batch.views)?;
    let value = scaled.to_scalar::<f32>()? as f64;
    if !value.is_finite() || value > MAX_LOSS {
        return Err(TrainError::Inconsistent(format!(
            "loss·2/V = {value}; stopping as the reference does (non-finite or > {MAX_LOSS})"
        )));
    }
    let mut terms = [0f64; 4];
    for (slot, t) in terms.iter_mut().zip(&report.terms) {
        *slot = t.to_scalar::<f32>()? as f64;
    }
    let forward_seconds = started.elapsed().as_secs_f64();
    let started = std::time::Instant::now();
    let store = (scaled / accumulation as f64)?.backward()?;
    let grads = params
        .vars()
        .iter()
        // Detached: a gradient computed by backprop still references the step's graph, and
        // summing or storing it would keep every step's graph alive. Checkpointed blocks' own
        // parameters have theirs from the recomputation.
        .map(|(_, v)| {
            let v = v.as_tensor();
            let from_graph = store.get(v).map(Tensor::detach);
            match (from_graph, recomputed.as_ref().and_then(|r| r.take(v))) {
                (Some(g), Some(r)) => g + r,
                (Some(g), None) | (None, Some(g)) => Ok(g),
                (None, None) => v.zeros_like(),
            }
        })
        .collect::<candle_core::Result<_>>()?;
    Ok(MicroStep {
        grads,
        total: report.total.to_scalar::<f32>()? as f64,
        terms,
        forward_seconds,
        backward_seconds: started.elapsed().as_secs_f64(),
    })
}

fn save_checkpoint(out: &Path, params: &TrainableParams, adamw: &AdamW, step: u64) -> Result<()> {
    let moments: Vec<(String, Tensor, Tensor)> = params
        .vars()
        .iter()
        .zip(&adamw.moments)
        .map(|((n, _), (m, v))| (n.clone(), m.clone(), v.clone()))
        .collect();
    checkpoint::save(
        out,
        &params.named_tensors(),
        &moments,
        &checkpoint::RunState {
            step,
            adamw_step: adamw.step,
        },
    )
}
