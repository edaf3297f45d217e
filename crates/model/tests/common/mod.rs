//! Helpers shared by the model tests: where the parity fixtures live, and tensor maxima.

// Each test binary uses its own subset of these.
#![allow(dead_code)]

use candle_core::Tensor;
use std::path::PathBuf;

/// `shared/fixtures/model` beside the repository.
pub fn fixtures() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/fixtures/model"
    ))
}

/// One fixture case, e.g. `pi3_tiny`.
pub fn fixture(case: &str) -> PathBuf {
    fixtures().join(case)
}

/// max |t| over all elements (f32 tensors), as `geoff3d weights compare` measures it.
pub fn max_abs(t: &Tensor) -> f32 {
    geoff3d_model::compare::max_abs(t).unwrap()
}
