//! Training samples from scene directories the project already reads (`images/`, `cams/`,
//! `depth/`, as `geoff3d synth` writes them): SPEC-TRAIN §1–3.

pub mod augment;
pub mod batch;
pub mod priors;
pub mod scene;
pub mod view;

pub use batch::{make_batch, Batch, SampleSettings};
pub use scene::TrainingScene;
