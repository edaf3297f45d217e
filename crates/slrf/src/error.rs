//! Typed errors of SLRF.

#[derive(Debug, thiserror::Error)]
pub enum SlrfError {
    #[error("scene has {0} usable views; at least 2 are needed to plan")]
    TooFewViews(usize),
    #[error("all {0} usable views are at one point: footprints cannot be separated")]
    AllViewsAtOnePoint(usize),
    /// A plan that cannot be right (mixed surveys, a wrong ground plane); the message says
    /// why, with the numbers and the fix.
    #[error("refusing to plan: {0}")]
    Implausible(String),
    #[error("invalid setting: {0}")]
    Setting(String),
    #[error("output directory {path}: {message}")]
    Output {
        path: std::path::PathBuf,
        message: String,
    },
    #[error("run: {0}")]
    Run(String),
    #[error(transparent)]
    Io(#[from] geoff3d_io::IoError),
}
