//! Differentiable building blocks the loss terms share (SPEC-TRAIN §5.1): norms, the log
//! mapping, Barron's robust criterion, the cross product, atan2 and masked means.

use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, D};

/// Floor on a squared norm before its square root. The value never changes a result (a norm
/// below 1e-15 is zero for every use here), but the gradient at a zero vector becomes 0 instead
/// of 0·∞ = NaN, as PyTorch's norm backward gives.
const SQUARED_NORM_FLOOR: f64 = 1e-30;

/// Euclidean norm over the last axis, kept as a length-1 axis: (…, C) → (…, 1).
pub fn norm_last(x: &Tensor) -> Result<Tensor> {
    x.sqr()?
        .sum_keepdim(D::Minus1)?
        .maximum(SQUARED_NORM_FLOOR)?
        .sqrt()
}

/// `x / max(‖x‖, eps)` over the last axis (`F.normalize`).
pub fn normalize_last(x: &Tensor, eps: f64) -> Result<Tensor> {
    x.broadcast_div(&norm_last(x)?.maximum(eps)?)
}

/// `log(1 + x)`.
pub fn log1p(x: &Tensor) -> Result<Tensor> {
    (x + 1.0)?.log()
}

/// The loss's log mapping over the last axis: `x/max(‖x‖, 1e-8)·log1p(‖x‖)`.
pub fn log_map(x: &Tensor) -> Result<Tensor> {
    let n = norm_last(x)?;
    x.broadcast_div(&n.maximum(1e-8)?)?
        .broadcast_mul(&log1p(&n)?)
}

/// Barron's robust regression with α = 0.5 and c = 0.05 on residual vectors over the last
/// axis: e = Σ (r/c)², ρ = (|α−2|/α)·((e/|α−2| + 1)^{α/2} − 1) = 3·((e/1.5 + 1)^{1/4} − 1).
/// (…, C) → (…).
pub fn robust(residual: &Tensor) -> Result<Tensor> {
    const C: f64 = 0.05;
    const ALPHA: f64 = 0.5;
    let a2 = (ALPHA - 2.0).abs();
    let e = (residual / C)?.sqr()?.sum(D::Minus1)?;
    // (·)^{1/4} as two square roots: the base is ≥ 1, so both are exact to rounding.
    let root = ((e / a2)? + 1.0)?.sqrt()?.sqrt()?;
    (root - 1.0)? * (a2 / ALPHA)
}

/// Cross product over a last axis of length 3.
pub fn cross(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let c = |t: &Tensor, i: usize| t.narrow(D::Minus1, i, 1);
    let (a0, a1, a2) = (c(a, 0)?, c(a, 1)?, c(a, 2)?);
    let (b0, b1, b2) = (c(b, 0)?, c(b, 1)?, c(b, 2)?);
    Tensor::cat(
        &[
            ((&a1 * &b2)? - (&a2 * &b1)?)?,
            ((&a2 * &b0)? - (&a0 * &b2)?)?,
            ((&a0 * &b1)? - (&a1 * &b0)?)?,
        ],
        D::Minus1,
    )
}

/// Dot product over the last axis: (…, C) → (…).
pub fn dot(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    (a * b)?.sum(D::Minus1)
}

/// `atan2(y, x)` elementwise with its gradient (candle has no atan2). Runs on the CPU in f64;
/// tensors on another device are moved for it, which the loss's few small tensors afford.
pub fn atan2(y: &Tensor, x: &Tensor) -> Result<Tensor> {
    let device = y.device().clone();
    let cpu = candle_core::Device::Cpu;
    let out = y
        .to_device(&cpu)?
        .contiguous()?
        .apply_op2_no_bwd(&x.to_device(&cpu)?.contiguous()?, &Atan2)?;
    // The value comes from the custom op, the gradient from its closed form.
    attach_atan2_gradient(&out.to_device(&device)?, y, x)
}

/// Gives `value` (= atan2(y, x), no graph) the derivatives ∂/∂y = x/(x²+y²) and
/// ∂/∂x = −y/(x²+y²), evaluated at the current y and x, by adding a term that is zero in value:
/// (y − sg y)·sg(∂y) + (x − sg x)·sg(∂x).
fn attach_atan2_gradient(value: &Tensor, y: &Tensor, x: &Tensor) -> Result<Tensor> {
    let (yd, xd) = (y.detach(), x.detach());
    let r2 = (xd.sqr()? + yd.sqr()?)?;
    let dy = (&xd / &r2)?;
    let dx = (yd.neg()? / &r2)?;
    let zero_y = ((y - &yd)? * dy)?;
    let zero_x = ((x - &xd)? * dx)?;
    (value + zero_y)? + zero_x
}

struct Atan2;

impl CustomOp2 for Atan2 {
    fn name(&self) -> &'static str {
        "atan2"
    }

    fn cpu_fwd(
        &self,
        y: &CpuStorage,
        ly: &Layout,
        x: &CpuStorage,
        lx: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        if ly.shape() != lx.shape() {
            candle_core::bail!("atan2: shapes {:?} and {:?} differ", ly.shape(), lx.shape());
        }
        let (CpuStorage::F32(ys), CpuStorage::F32(xs)) = (y, x) else {
            candle_core::bail!("atan2: f32 tensors only");
        };
        let (Some((ys0, ys1)), Some((xs0, xs1))) =
            (ly.contiguous_offsets(), lx.contiguous_offsets())
        else {
            candle_core::bail!("atan2: contiguous tensors only");
        };
        let out: Vec<f32> = ys[ys0..ys1]
            .iter()
            .zip(&xs[xs0..xs1])
            .map(|(&y, &x)| (y as f64).atan2(x as f64) as f32)
            .collect();
        Ok((CpuStorage::F32(out), ly.shape().clone()))
    }
}

/// Σ(values·mask) / count, or 0 where the count is 0 (an empty selection contributes nothing
/// and passes no gradient). `count` is the number of ones in `mask`, known on the host.
pub fn masked_mean(values: &Tensor, mask: &Tensor, count: usize) -> Result<Tensor> {
    let sum = (values * mask)?.sum_all()?;
    if count == 0 {
        sum.zeros_like()
    } else {
        sum / count as f64
    }
}

/// The mean of a list of equally shaped tensors' elements taken together (`torch.cat(…).mean()`),
/// 0 for an empty list.
pub fn mean_of_concat(parts: &[Tensor], device: &candle_core::Device) -> Result<Tensor> {
    if parts.is_empty() {
        return Tensor::zeros((), candle_core::DType::F32, device);
    }
    let n: usize = parts.iter().map(|p| p.elem_count()).sum();
    let sum = parts
        .iter()
        .map(|p| p.sum_all())
        .collect::<Result<Vec<_>>>()?;
    Tensor::stack(&sum, 0)?.sum_all()? / n as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn atan2_value_and_gradient_match_closed_forms() {
        let ys = [0.3f32, 1e-12, 2.0, 0.5];
        let xs = [1.0f32, -0.7, 0.1, -2.0];
        let y = Var::new(&ys[..], &Device::Cpu).unwrap();
        let x = Var::new(&xs[..], &Device::Cpu).unwrap();
        let out = atan2(y.as_tensor(), x.as_tensor()).unwrap();
        let got: Vec<f32> = out.to_vec1().unwrap();
        let grads = out.sum_all().unwrap().backward().unwrap();
        let gy: Vec<f32> = grads.get(y.as_tensor()).unwrap().to_vec1().unwrap();
        let gx: Vec<f32> = grads.get(x.as_tensor()).unwrap().to_vec1().unwrap();
        for i in 0..4 {
            let (yv, xv) = (ys[i] as f64, xs[i] as f64);
            assert!((got[i] as f64 - yv.atan2(xv)).abs() < 1e-6);
            let r2 = xv * xv + yv * yv;
            assert!((gy[i] as f64 - xv / r2).abs() < 1e-5 * (xv / r2).abs().max(1.0));
            assert!((gx[i] as f64 + yv / r2).abs() < 1e-5 * (yv / r2).abs().max(1.0));
        }
    }

    #[test]
    fn norm_of_zero_vector_has_zero_gradient() {
        let v = Var::new(&[[0f32, 0., 0.], [3., 4., 0.]], &Device::Cpu).unwrap();
        let n = norm_last(v.as_tensor()).unwrap();
        assert_eq!(n.flatten_all().unwrap().to_vec1::<f32>().unwrap()[1], 5.0);
        let g = n.sum_all().unwrap().backward().unwrap();
        let g: Vec<Vec<f32>> = g.get(v.as_tensor()).unwrap().to_vec2().unwrap();
        assert_eq!(g[0], vec![0.0, 0.0, 0.0]);
        assert!((g[1][0] - 0.6).abs() < 1e-6 && (g[1][1] - 0.8).abs() < 1e-6);
    }

    #[test]
    fn robust_criterion_matches_barron_alpha_half() {
        let r = Tensor::new(&[[0.05f32, 0.0], [0.0, 0.0], [0.1, 0.1]], &Device::Cpu).unwrap();
        let got: Vec<f32> = robust(&r).unwrap().to_vec1().unwrap();
        for (g, e) in got.iter().zip([1.0f64, 0.0, 8.0]) {
            let want = 3.0 * ((e / 1.5 + 1.0).powf(0.25) - 1.0);
            assert!((*g as f64 - want).abs() < 1e-6, "{g} vs {want}");
        }
    }
}
