//! Errors of the training crate.

/// What can go wrong while evaluating the criterion or reading its inputs.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A tensor the criterion needs is absent from the named inputs.
    #[error("missing tensor `{0}` in the criterion inputs")]
    MissingTensor(String),
    /// A tensor has a shape the criterion cannot use.
    #[error("tensor `{name}` has shape {got:?}, expected {expected}")]
    Shape {
        name: String,
        got: Vec<usize>,
        expected: String,
    },
    /// The inputs disagree with each other (e.g. a per-sample flag that differs between views).
    #[error("inconsistent criterion inputs: {0}")]
    Inconsistent(String),
    /// A training data file is missing or malformed.
    #[error("{}: {reason}", path.display())]
    Data {
        path: std::path::PathBuf,
        reason: String,
    },
    /// Reading a scene file failed.
    #[error(transparent)]
    Io(#[from] geoff3d_io::IoError),
    /// The network failed.
    #[error(transparent)]
    Model(#[from] geoff3d_model::ModelError),
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

pub type Result<T> = std::result::Result<T, TrainError>;
