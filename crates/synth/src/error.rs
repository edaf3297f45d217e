//! Typed errors of the synthetic benchmark.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("invalid synth option: {0}")]
    Option(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: cannot write the PNG image: {message}")]
    Image { path: PathBuf, message: String },
    #[error(transparent)]
    SceneIo(#[from] geoff3d_io::IoError),
    #[error("profile {source_name}: {message}")]
    Profile {
        source_name: String,
        message: String,
    },
    #[error("simulated predictor needs ground truth: view {name}: {message}")]
    MissingGroundTruth { name: String, message: String },
}

impl SynthError {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        SynthError::Io {
            path: path.into(),
            source,
        }
    }
}
