//! Scene import and file formats of geoff3d.
//!
//! A scene directory is the public benchmark layout (`images/`, `cams/`, `depth/`,
//! `priors.csv`, `scene.json`) or a bare folder of drone JPEGs; [`scene::load_scene`] turns
//! either into a [`scene::Scene`] georeferenced to local ENU.

// `!(x > 0.0)` is deliberate: unlike `x <= 0.0` it is also true for NaN, which must be refused.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod altitude_check;
pub mod atomic;
pub mod cameras_json;
pub mod cams;
pub mod chunk_artifact;
pub mod cloud_plot;
pub mod cog;
pub mod colmap;
pub mod copc;
pub mod depth;
pub mod error;
pub mod image_meta;
pub mod jpeg;
pub mod las;
mod las14;
pub mod laz_parts;
pub mod natural;
pub mod npy;
pub mod ply;
pub mod priors_csv;
pub mod raster;
pub mod rgb;
pub mod run_alignment;
pub mod scene;
mod scene_load;
pub mod xmp;

pub use error::IoError;
pub use scene::{load_scene, Scene, View};
