//! Scene import and file formats of geoff3d.
//!
//! A scene directory is the public benchmark layout (`images/`, `cams/`, `depth/`,
//! `priors.csv`, `scene.json`) or a bare folder of drone JPEGs; [`scene::load_scene`] turns
//! either into a [`scene::Scene`] georeferenced to local ENU.

pub mod cams;
pub mod depth;
pub mod error;
pub mod natural;
pub mod npy;
pub mod scene;
mod scene_load;

pub use error::IoError;
pub use scene::{load_scene, Scene, View};
