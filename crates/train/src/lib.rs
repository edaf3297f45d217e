//! Training GeoFF3D the way the authors do (`SPEC-TRAIN.md`).
//!
//! * [`criterion`]: the four loss terms of both stages (§5), with candle's automatic
//!   differentiation, so the gradients are the ones the reference back-propagates;
//! * [`samples`]: batches from scene directories (§1–3): views, resolution, augmentation, priors;
//! * [`optim`]: AdamW, parameter groups, schedule, clipping (§6);
//! * [`init`] and [`trainer`]: where the weights start, the loop, checkpoints, `log.jsonl`.

pub mod criterion;
pub mod error;
pub mod init;
pub mod optim;
pub mod samples;
pub mod trainer;

pub use criterion::{Criterion, LossReport, Stage};
pub use error::TrainError;
