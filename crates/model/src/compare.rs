//! How far one set of tensors is from a reference (`geoff3d weights compare`): per tensor,
//! max|Δ| relative to max|ref|, the measure the parity fixtures are held to.

use crate::error::{ModelError, Result};
use candle_core::{DType, Device, Tensor};
use std::collections::HashMap;
use std::path::Path;

/// One tensor's distance from its reference.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorDiff {
    pub name: String,
    pub max_abs_diff: f32,
    pub max_abs_ref: f32,
}

impl TensorDiff {
    /// max|Δ| / max|ref| (an all-zero reference counts as scale 1e-12, so any difference shows).
    pub fn relative(&self) -> f32 {
        self.max_abs_diff / self.max_abs_ref.max(1e-12)
    }
}

fn op<T>(context: &str, r: candle_core::Result<T>) -> Result<T> {
    r.map_err(|source| ModelError::Tensor {
        context: context.to_string(),
        source,
    })
}

/// max |t| over all elements; a NaN counts as infinite, so it cannot hide behind the maximum.
pub fn max_abs(t: &Tensor) -> candle_core::Result<f32> {
    let values: Vec<f32> = t.flatten_all()?.to_vec1()?;
    Ok(values.iter().fold(0f32, |m, v| {
        if v.is_nan() {
            f32::INFINITY
        } else {
            m.max(v.abs())
        }
    }))
}

/// `have` against `want`, both compared in f32 on the CPU. Shapes must agree.
pub fn diff(name: &str, have: &Tensor, want: &Tensor) -> Result<TensorDiff> {
    if have.dims() != want.dims() {
        return Err(ModelError::Input {
            name: name.to_string(),
            reason: format!("shape {:?}, reference {:?}", have.dims(), want.dims()),
        });
    }
    let f32_cpu = |t: &Tensor| t.to_device(&Device::Cpu)?.to_dtype(DType::F32);
    let have = op(name, f32_cpu(have))?;
    let want = op(name, f32_cpu(want))?;
    let delta = op(name, (&have - &want).and_then(|d| max_abs(&d)))?;
    Ok(TensorDiff {
        name: name.to_string(),
        max_abs_diff: delta,
        max_abs_ref: op(name, max_abs(&want))?,
    })
}

fn load(path: &Path) -> Result<HashMap<String, Tensor>> {
    candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| ModelError::WeightFile {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// Every tensor of `reference` (or only `keys`) against the same name in `output`, in name
/// order. A name absent from `output` is an error naming it.
pub fn compare_files(
    output: &Path,
    reference: &Path,
    keys: Option<&[String]>,
) -> Result<Vec<TensorDiff>> {
    let have = load(output)?;
    let want = load(reference)?;
    let mut names: Vec<String> = match keys {
        Some(k) => k.to_vec(),
        None => want.keys().cloned().collect(),
    };
    names.sort();
    names
        .iter()
        .map(|name| {
            let w = want.get(name).ok_or_else(|| ModelError::Input {
                name: name.clone(),
                reason: format!("not in the reference {}", reference.display()),
            })?;
            let h = have.get(name).ok_or_else(|| ModelError::Input {
                name: name.clone(),
                reason: format!("not in {}", output.display()),
            })?;
            diff(name, h, w)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(v: &[f32]) -> Tensor {
        Tensor::from_slice(v, v.len(), &Device::Cpu).unwrap()
    }

    #[test]
    fn relative_difference_is_max_delta_over_max_reference() {
        let d = diff("x", &t(&[1.0, -2.5, 3.0]), &t(&[1.0, -2.0, 4.0])).unwrap();
        assert_eq!(d.max_abs_diff, 1.0);
        assert_eq!(d.max_abs_ref, 4.0);
        assert_eq!(d.relative(), 0.25);
    }

    #[test]
    fn a_nan_is_an_infinite_difference_and_shapes_must_agree() {
        let d = diff("x", &t(&[f32::NAN, 1.0]), &t(&[0.0, 1.0])).unwrap();
        assert!(d.relative().is_infinite());
        let err = diff("x", &t(&[1.0]), &t(&[1.0, 2.0])).unwrap_err();
        assert!(
            err.to_string().contains("shape [1], reference [2]"),
            "{err}"
        );
    }
}
