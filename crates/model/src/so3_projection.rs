//! The camera head's nine raw values → a rotation, as the reference does: rows L2-normalised,
//! then the closest rotation (SVD with the determinant fixed to +1), `svd(Mᵀ) = U S Vᵀ`,
//! `R = V·diag(1,1,det)·Uᵀ`. Computed per view on the host in f64, as an operation with its
//! exact derivative, so that training reaches the camera head's rotation output.

use crate::error::{ModelError, Result};
use candle_core::{CpuStorage, CustomOp1, Device, Layout, Shape, Tensor};
use nalgebra::{Matrix3, Vector3};

/// The rows of the 9 raw values (row-major), each divided by max(‖row‖, 1e-12), with the norms.
fn normalised_rows(raw: &[f32]) -> (Matrix3<f64>, [f64; 3]) {
    let mut m = Matrix3::from_fn(|r, c| raw[3 * r + c] as f64);
    let mut norms = [0.0; 3];
    for (r, norm) in norms.iter_mut().enumerate() {
        *norm = m.row(r).norm().max(1e-12);
        let row = m.row(r) / *norm;
        m.set_row(r, &row);
    }
    (m, norms)
}

/// M = U S Vᵀ with the determinant sign d folded in: returns (U, signed singular values S·D,
/// V·D) so that the rotation is U·(V·D)ᵀ, D = diag(1, 1, d).
fn signed_svd(m: &Matrix3<f64>) -> Option<(Matrix3<f64>, Vector3<f64>, Matrix3<f64>)> {
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let d = (u * vt).determinant().signum();
    let flip = Vector3::new(1.0, 1.0, d);
    let s = svd.singular_values.component_mul(&flip);
    let v = vt.transpose() * Matrix3::from_diagonal(&flip);
    Some((u, s, v))
}

/// The rotation of 9 raw values (see the module documentation).
pub fn rotation_from_raw(raw: &[f32]) -> Result<Matrix3<f64>> {
    if raw.len() != 9 {
        return Err(ModelError::Input {
            name: "camera_head.fc_rot".into(),
            reason: format!("{} values, expected 9", raw.len()),
        });
    }
    let (m, _) = normalised_rows(raw);
    let (u, _, v) = signed_svd(&m).ok_or_else(|| ModelError::Input {
        name: "camera_head.fc_rot".into(),
        reason: "SVD did not converge".into(),
    })?;
    Ok(u * v.transpose())
}

/// The derivative of the loss w.r.t. the 9 raw values from its derivative `g` w.r.t. R.
///
/// With M = U S' V'ᵀ (signed values, see [`signed_svd`]) and R = U V'ᵀ, a change dM gives
/// Uᵀ dR V' = Ω with Ω_ij = (X_ij − X_ji)/(s'_i + s'_j), X = Uᵀ dM V'. Hence, with
/// A = Uᵀ G V', ∂L/∂M = U [K ∘ (A − Aᵀ)] V'ᵀ, K_ij = 1/(s'_i + s'_j) off the diagonal. The row
/// normalisation n = m/‖m‖ then contributes (g − (g·n) n)/‖m‖ per row.
fn raw_gradient(raw: &[f32], g: &Matrix3<f64>) -> Option<[f64; 9]> {
    let (m, norms) = normalised_rows(raw);
    let (u, s, v) = signed_svd(&m)?;
    let a = u.transpose() * g * v;
    let mut inner = Matrix3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            if i != j {
                let sum = s[i] + s[j];
                // Equal and opposite signed values make the projection singular; a tiny floor
                // keeps the gradient finite there.
                let sum = if sum.abs() < 1e-12 {
                    1e-12_f64.copysign(sum)
                } else {
                    sum
                };
                inner[(i, j)] = (a[(i, j)] - a[(j, i)]) / sum;
            }
        }
    }
    let dm = u * inner * v.transpose();
    let mut out = [0.0; 9];
    for r in 0..3 {
        let n = m.row(r);
        let gr = dm.row(r);
        let along = gr.dot(&n);
        for c in 0..3 {
            out[3 * r + c] = (gr[c] - along * n[c]) / norms[r];
        }
    }
    Some(out)
}

/// (P, 9) raw values → (P, 9) row-major rotations, with its backward pass.
struct ClosestRotation;

fn raw_values(storage: &CpuStorage, layout: &Layout) -> candle_core::Result<Vec<f32>> {
    let CpuStorage::F32(values) = storage else {
        candle_core::bail!("closest rotation: f32 input expected");
    };
    let Some((start, end)) = layout.contiguous_offsets() else {
        candle_core::bail!("closest rotation: contiguous input expected");
    };
    Ok(values[start..end].to_vec())
}

impl CustomOp1 for ClosestRotation {
    fn name(&self) -> &'static str {
        "closest-rotation"
    }

    fn cpu_fwd(
        &self,
        storage: &CpuStorage,
        layout: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let raw = raw_values(storage, layout)?;
        let mut out = Vec::with_capacity(raw.len());
        for view in raw.chunks(9) {
            let r = rotation_from_raw(view).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
            out.extend((0..9).map(|k| r[(k / 3, k % 3)] as f32));
        }
        Ok((CpuStorage::F32(out), layout.shape().clone()))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let raw: Vec<f32> = arg.flatten_all()?.to_vec1()?;
        let grad: Vec<f32> = grad_res.flatten_all()?.to_vec1()?;
        let mut out = Vec::with_capacity(raw.len());
        for (view, g) in raw.chunks(9).zip(grad.chunks(9)) {
            let g = Matrix3::from_fn(|r, c| g[3 * r + c] as f64);
            let d = raw_gradient(view, &g).ok_or_else(|| {
                candle_core::Error::Msg("closest rotation: SVD did not converge".into())
            })?;
            out.extend(d.iter().map(|&v| v as f32));
        }
        Ok(Some(Tensor::from_vec(out, arg.shape(), arg.device())?))
    }
}

/// Rotations (P, 3, 3) of the camera head's raw values (P, 9), on the device of `raw`; the
/// gradient flows back to `raw`.
pub fn rotations(raw: &Tensor) -> Result<Tensor> {
    let device = raw.device().clone();
    let p = raw.dim(0)?;
    let on_host = raw.to_device(&Device::Cpu)?.contiguous()?;
    let r = on_host.apply_op1(ClosestRotation)?;
    Ok(r.to_device(&device)?.reshape((p, 3, 3))?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    /// Σ W∘R(raw) for a fixed W: its gradient against central differences in f64.
    #[test]
    fn gradient_matches_finite_differences() {
        let raws: [[f32; 9]; 2] = [
            [0.3, -1.2, 0.5, 2.0, 0.1, -0.7, 0.05, 0.9, 1.4],
            // Determinant −1: the sign fix is part of the function.
            [-1.0, 0.2, 0.1, 0.05, -0.9, 0.3, 0.2, -0.1, -1.1],
        ];
        let w = Matrix3::new(0.7, -0.3, 0.2, 0.1, 0.9, -0.5, -0.4, 0.6, 0.8);
        let objective = |raw: &[f64; 9]| -> f64 {
            let mut m = Matrix3::from_fn(|r, c| raw[3 * r + c]);
            for r in 0..3 {
                let row = m.row(r) / m.row(r).norm();
                m.set_row(r, &row);
            }
            let (u, _, v) = signed_svd(&m).unwrap();
            (u * v.transpose()).component_mul(&w).sum()
        };
        for raw in raws {
            let analytic = raw_gradient(&raw, &w).unwrap();
            let base: [f64; 9] = raw.map(|v| v as f64);
            for k in 0..9 {
                let (mut plus, mut minus) = (base, base);
                plus[k] += 1e-6;
                minus[k] -= 1e-6;
                let numeric = (objective(&plus) - objective(&minus)) / 2e-6;
                assert!(
                    (numeric - analytic[k]).abs() < 1e-6,
                    "{k}: {numeric} vs {}",
                    analytic[k]
                );
            }
        }
        // Through candle: the op's backward gives the same numbers.
        let var = Var::new(&[raws[0]], &Device::Cpu).unwrap();
        let r = rotations(var.as_tensor()).unwrap();
        let wt = Tensor::new(
            &[[[0.7f32, -0.3, 0.2], [0.1, 0.9, -0.5], [-0.4, 0.6, 0.8]]],
            &Device::Cpu,
        )
        .unwrap();
        let grads = (r * wt).unwrap().sum_all().unwrap().backward().unwrap();
        let g: Vec<f32> = grads
            .get(var.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let analytic = raw_gradient(&raws[0], &w).unwrap();
        for k in 0..9 {
            assert!((g[k] as f64 - analytic[k]).abs() < 1e-6);
        }
    }
}
