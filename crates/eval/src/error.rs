//! Typed errors of the evaluation.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Io(#[from] geoff3d_io::IoError),
    /// A cloud with no usable point.
    #[error("{which} point cloud{}: no finite point to evaluate", .path.as_ref().map(|p| format!(" ({})", p.display())).unwrap_or_default())]
    EmptyCloud {
        which: &'static str,
        path: Option<PathBuf>,
    },
    /// Inputs that cannot be evaluated as given.
    #[error("{0}")]
    Input(String),
}

pub type Result<T> = std::result::Result<T, EvalError>;
