//! Synthetic UAV benchmark of geoff3d. Everything this crate produces is **simulated** and is
//! labelled so (`scene.json` has `"simulated": true`).
//!
//! - [`world`]: a procedural world — terrain height field, buildings along streets, trees — and
//!   its textures ([`texture`]);
//! - [`render`]: a ray caster over that world (uniform-grid acceleration) giving RGB with sun
//!   shading and exact z-depth (sky = 0);
//! - [`layout`]: the camera layouts of the presets (`block` lawnmower survey, `corridor` line);
//! - [`scene_writer`]: writes a generated scene in the ordinary benchmark layout;
//! - [`simulated`]: a `Predictor` that returns the ground truth with seeded, configurable errors.

pub mod error;
pub mod generate;
mod grid_walk;
pub mod layout;
pub mod noise;
pub mod profile;
pub mod render;
pub mod scene_writer;
pub mod simulated;
pub mod surface_truth;
pub mod texture;
pub mod world;

pub use error::SynthError;
pub use generate::{plan_scene, Preset, SynthOptions, SynthScene};
pub use profile::Profile;
pub use scene_writer::{generate_scene, write_scene};
pub use simulated::SimulatedPredictor;

/// Name written to `scene.json` as the generator.
pub const GENERATOR: &str = "geoff3d-synth";
/// Version written to `scene.json`: bump when the same seed would give a different scene.
pub const GENERATOR_VERSION: &str = env!("CARGO_PKG_VERSION");
