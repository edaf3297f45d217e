//! Evaluation protocol of geoff3d (SPEC-EVAL.md): accuracy, completeness, Chamfer-L1 and
//! F-scores of a reconstructed cloud against ground truth; ATE, rotation error, RPE and the
//! gravity-direction error of its cameras; seam errors between adjacent chunks; the alignment
//! modes that decide what is compared (`paper`, `none`, `cameras`).

pub mod align;
pub mod cloud_metrics;
pub mod error;
pub mod evaluate;
pub mod nn;
pub mod pose_metrics;
pub mod report;
pub mod run_seams;
pub mod sample;
pub mod scene_gt;
pub mod seam;

pub use align::{AlignMode, IcpInit, IcpParams};
pub use error::EvalError;
pub use evaluate::{evaluate, EvalInput, EvalOptions};
pub use report::Report;
