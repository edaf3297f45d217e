//! Choosing the compute device: the CPU always, a CUDA GPU when built with the `cuda` feature.

use crate::error::{ModelError, Result};
use candle_core::Device;

/// `cpu` or `cuda` (`cuda:N` for another GPU).
pub fn device_from_name(name: &str) -> Result<Device> {
    match name {
        "cpu" => Ok(Device::Cpu),
        n if n == "cuda" || n.starts_with("cuda:") => cuda(n),
        other => Err(ModelError::Device(other.to_string())),
    }
}

#[cfg(feature = "cuda")]
fn cuda(name: &str) -> Result<Device> {
    let ordinal = match name.split_once(':') {
        Some((_, i)) => i
            .parse()
            .map_err(|_| ModelError::Device(name.to_string()))?,
        None => 0,
    };
    // No GPU, a driver older than the build's CUDA, or a missing library: say which.
    Device::new_cuda(ordinal).map_err(|e| ModelError::DeviceFailed {
        name: name.to_string(),
        reason: e.to_string(),
    })
}

#[cfg(not(feature = "cuda"))]
fn cuda(name: &str) -> Result<Device> {
    Err(ModelError::Device(name.to_string()))
}
