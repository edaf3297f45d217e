//! SLRF, the spatial large-scale reconstruction framework of GeoFF3D: footprint-guided
//! chunking and centre-out ordering (`plan`), with inference, alignment and fusion built on it.

pub mod error;
pub mod plan;

pub use error::SlrfError;
pub use plan::{plan_scene, Plan, PlanSettings};
