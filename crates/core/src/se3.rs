//! Rigid transforms (rotation + translation) in f64.

use crate::{Mat3, Mat4, Vec3};
use serde::{Deserialize, Serialize};

/// A rigid transform `p ↦ R·p + t`. Used for camera-to-world poses.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Se3 {
    pub r: Mat3,
    pub t: Vec3,
}

impl Default for Se3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Se3 {
    pub fn identity() -> Self {
        Self {
            r: Mat3::identity(),
            t: Vec3::zeros(),
        }
    }

    pub fn new(r: Mat3, t: Vec3) -> Self {
        Self { r, t }
    }

    /// From a homogeneous 4×4 matrix; the bottom row is not checked (see `geoff3d-io` for the
    /// validating parser of camera files).
    pub fn from_matrix4(m: &Mat4) -> Self {
        Self {
            r: m.fixed_view::<3, 3>(0, 0).into_owned(),
            t: m.fixed_view::<3, 1>(0, 3).into_owned(),
        }
    }

    pub fn to_matrix4(&self) -> Mat4 {
        let mut m = Mat4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.r);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.t);
        m
    }

    /// Rows of the 4×4 matrix, the layout of `cameras.json`.
    pub fn to_rows(&self) -> [[f64; 4]; 4] {
        let m = self.to_matrix4();
        std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
    }

    pub fn from_rows(rows: &[[f64; 4]; 4]) -> Self {
        Self::from_matrix4(&Mat4::from_fn(|i, j| rows[i][j]))
    }

    /// `self ∘ other`: apply `other` first.
    pub fn compose(&self, other: &Se3) -> Se3 {
        Se3 {
            r: self.r * other.r,
            t: self.r * other.t + self.t,
        }
    }

    pub fn inverse(&self) -> Se3 {
        let rt = self.r.transpose();
        Se3 {
            r: rt,
            t: -(rt * self.t),
        }
    }

    pub fn apply(&self, p: &Vec3) -> Vec3 {
        self.r * p + self.t
    }

    /// Rotate a direction (no translation).
    pub fn apply_dir(&self, d: &Vec3) -> Vec3 {
        self.r * d
    }

    /// For a camera-to-world pose: the camera centre in the world.
    pub fn center(&self) -> Vec3 {
        self.t
    }

    pub fn is_finite(&self) -> bool {
        self.r.iter().chain(self.t.iter()).all(|x| x.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::exp_so3;
    use proptest::prelude::*;

    fn se3_strategy() -> impl Strategy<Value = Se3> {
        (
            prop::array::uniform3(-3.0f64..3.0),
            prop::array::uniform3(-1e3f64..1e3),
        )
            .prop_map(|(w, t)| Se3::new(exp_so3(&Vec3::from(w)), Vec3::from(t)))
    }

    proptest! {
        #[test]
        fn inverse_undoes(a in se3_strategy(), p in prop::array::uniform3(-1e3f64..1e3)) {
            let p = Vec3::from(p);
            let q = a.inverse().apply(&a.apply(&p));
            prop_assert!((q - p).norm() < 1e-8);
        }

        #[test]
        fn compose_matches_sequential_application(a in se3_strategy(), b in se3_strategy(),
                                                  p in prop::array::uniform3(-1e3f64..1e3)) {
            let p = Vec3::from(p);
            let lhs = a.compose(&b).apply(&p);
            let rhs = a.apply(&b.apply(&p));
            prop_assert!((lhs - rhs).norm() < 1e-8);
        }

        #[test]
        fn matrix_round_trip(a in se3_strategy()) {
            let b = Se3::from_matrix4(&a.to_matrix4());
            prop_assert!((a.r - b.r).norm() == 0.0 && (a.t - b.t).norm() == 0.0);
            let c = Se3::from_rows(&a.to_rows());
            prop_assert!(a == c);
        }
    }
}
