//! SLRF, the spatial large-scale reconstruction framework of GeoFF3D: footprint-guided
//! chunking and centre-out ordering (`plan`), with inference, alignment and fusion built on it.

// `!(x > 0.0)` is deliberate: unlike `x <= 0.0` it is also true for NaN, which must be refused.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod align;
pub mod error;
pub mod fuse;
pub mod ground_plane;
pub mod maps;
pub mod perturb;
pub mod plan;
pub mod report_html;
pub mod run;

pub use error::SlrfError;
pub use plan::{plan_scene, Plan, PlanSettings};
