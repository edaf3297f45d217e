//! Clipping of the global gradient norm (`torch.nn.utils.clip_grad_norm_`).

use candle_core::{Result, Tensor};

/// Scales `grads` so that their global L2 norm is at most `max_norm`: the factor is
/// max_norm/(norm + 1e-6), applied when below 1, as PyTorch does. Returns the norm before
/// clipping (computed in f64 from each tensor's squared sum).
pub fn clip_global_norm(grads: &mut [Tensor], max_norm: f64) -> Result<f64> {
    let mut squared = 0f64;
    for g in grads.iter() {
        let n = g
            .sqr()?
            .sum_all()?
            .to_dtype(candle_core::DType::F64)?
            .to_scalar::<f64>()?;
        squared += n;
    }
    let norm = squared.sqrt();
    let factor = max_norm / (norm + 1e-6);
    if factor < 1.0 {
        for g in grads.iter_mut() {
            *g = (&*g * factor)?;
        }
    }
    Ok(norm)
}
