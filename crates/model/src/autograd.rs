//! Which path a layer takes. The fast inference kernels (fused attention, the CPU products,
//! the vectorised GELU, candle's LayerNorm kernel, the host-side resamplings and the camera
//! head's SVD on the host) have no backward pass. When any operand needs a gradient (training
//! with trainable parameters, see [`crate::params::TrainableParams`]) the layers use candle's
//! differentiable compositions of the same arithmetic instead, so one network definition serves
//! inference, parity and training.

use candle_core::Tensor;

/// True when any of `tensors` is a trainable variable or derived from one.
pub fn needs_grad(tensors: &[&Tensor]) -> bool {
    tensors.iter().any(|t| t.track_op())
}
