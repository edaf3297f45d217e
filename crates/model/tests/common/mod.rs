//! Helpers shared by the model tests: where the parity fixtures live, and tensor maxima.

// Each test binary uses its own subset of these.
#![allow(dead_code)]

use candle_core::{DType, Tensor};
use std::collections::{BTreeMap, HashMap};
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

/// Every tensor of `reference` against the same name in `got`, in name order, held to
/// max|port − ref| ≤ 1e-4 · max|ref| (+1e-7, for all-zero references); `select` may narrow
/// both sides first (e.g. to the views where a tensor is defined). The failures, named.
pub fn parity_failures(
    reference: &HashMap<String, Tensor>,
    got: &BTreeMap<String, Tensor>,
    select: impl Fn(&str, Tensor, Tensor) -> (Tensor, Tensor),
) -> Vec<String> {
    let mut failures = Vec::new();
    let mut names: Vec<&String> = reference.keys().collect();
    names.sort();
    for name in names {
        let want = reference[name].to_dtype(DType::F32).unwrap();
        let Some(have) = got.get(name) else {
            failures.push(format!("{name}: not produced"));
            continue;
        };
        if have.dims() != want.dims() {
            failures.push(format!(
                "{name}: shape {:?}, reference {:?}",
                have.dims(),
                want.dims()
            ));
            continue;
        }
        let (have, want) = select(name, have.clone(), want);
        let scale = max_abs(&want);
        let err = max_abs(&(have - &want).unwrap());
        if err.is_nan() || err > 1e-4 * scale + 1e-7 {
            failures.push(format!(
                "{name}: max|Δ| {err:.3e}, max|ref| {scale:.3e}, relative {:.3e}",
                err / scale.max(1e-12)
            ));
        }
    }
    failures
}
