//! Typed errors of the model crate: every message names the file or tensor involved.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: invalid model config: {reason}", path.display())]
    Config { path: PathBuf, reason: String },
    #[error("unknown model preset or config file '{0}' (presets: pi3, pi3x, geoff3d)")]
    UnknownPreset(String),
    #[error("{}: cannot read weights: {reason}", path.display())]
    WeightFile { path: PathBuf, reason: String },
    #[error("{}: {} missing and {} mis-shaped tensors: {}", path.display(), missing.len(), mismatched.len(), summarise(missing, mismatched))]
    Weights {
        path: PathBuf,
        missing: Vec<String>,
        mismatched: Vec<String>,
    },
    #[error("input '{name}': {reason}")]
    Input { name: String, reason: String },
    #[error("tensor operation failed in {context}: {source}")]
    Tensor {
        context: String,
        source: candle_core::Error,
    },
    #[error("device '{0}' is not available in this build (rebuild with the 'cuda' feature) or on this machine")]
    Device(String),
    #[error("device '{name}' could not be opened: {reason}")]
    DeviceFailed { name: String, reason: String },
}

fn summarise(missing: &[String], mismatched: &[String]) -> String {
    let mut names: Vec<&str> = missing
        .iter()
        .chain(mismatched)
        .map(String::as_str)
        .take(8)
        .collect();
    let total = missing.len() + mismatched.len();
    if total > names.len() {
        names.push("…");
    }
    names.join(", ")
}

/// Attach a context string to candle errors.
pub(crate) trait Ctx<T> {
    fn ctx(self, context: &str) -> std::result::Result<T, ModelError>;
}

impl<T> Ctx<T> for candle_core::Result<T> {
    fn ctx(self, context: &str) -> std::result::Result<T, ModelError> {
        self.map_err(|source| ModelError::Tensor {
            context: context.to_string(),
            source,
        })
    }
}

impl From<candle_core::Error> for ModelError {
    fn from(source: candle_core::Error) -> Self {
        ModelError::Tensor {
            context: "forward pass".to_string(),
            source,
        }
    }
}

pub type Result<T> = std::result::Result<T, ModelError>;
