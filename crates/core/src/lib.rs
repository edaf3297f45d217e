//! Geometry core of geoff3d: rigid and similarity transforms, the gravity-preserving GA-Sim
//! transform, pinhole cameras and rays, geodesy (WGS84, ECEF, local ENU, UTM), robust
//! statistics, seeded randomness and the predictor interface that SLRF drives.
//!
//! Conventions (see DESIGN.md): world = local ENU (x east, y north, z up, metres); poses are
//! camera-to-world with OpenCV camera axes; intrinsics in pixels; pixel (u, v) has its centre at
//! (u + 0.5, v + 0.5); depth is z-depth in metres with 0 = invalid; all geometry in f64.

// `!(x > 0.0)` is deliberate: unlike `x <= 0.0` it is also true for NaN, which must be refused.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod allocator;
pub mod camera;
pub mod depth_map;
pub mod enu_utm;
pub mod gasim;
pub mod geodesy;
pub mod hash;
pub mod predictor;
pub mod rng;
pub mod rotation;
pub mod se3;
pub mod sim3;
pub mod stats;
pub mod utm;

pub use camera::Pinhole;
pub use gasim::GaSim;
pub use geodesy::{Ecef, EnuFrame, Geodetic};
pub use se3::Se3;
pub use sim3::Sim3;

/// 3-D vector in f64 (metres unless stated otherwise).
pub type Vec3 = nalgebra::Vector3<f64>;
/// 3×3 matrix in f64.
pub type Mat3 = nalgebra::Matrix3<f64>;
/// 4×4 matrix in f64.
pub type Mat4 = nalgebra::Matrix4<f64>;
