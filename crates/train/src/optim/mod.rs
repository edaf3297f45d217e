//! Optimisation as the authors train (SPEC-TRAIN §6): AdamW with per-module learning rates and
//! the weight-decay rule, a linear warm-up then half-cycle cosine schedule, and clipping of the
//! global gradient norm.

mod adamw;
mod clip;
mod groups;
mod schedule;

pub use adamw::{AdamW, AdamWSettings};
pub use clip::clip_global_norm;
pub use groups::{ParamGroup, ParamGroups};
pub use schedule::learning_rate;
