//! Training GeoFF3D the way the authors do (`SPEC-TRAIN.md`).
//!
//! Today this crate holds the training criterion (§5): the four loss terms of both stages,
//! evaluated with candle's automatic differentiation so that the gradients with respect to the
//! network's outputs are the ones the reference back-propagates (stop-gradients included).

pub mod criterion;
pub mod error;
pub mod optim;

pub use criterion::{Criterion, LossReport, Stage};
pub use error::TrainError;
