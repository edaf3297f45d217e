//! GA-Sim: the gravity-preserving similarity of GeoFF3D (scale, yaw about the world z axis,
//! 3-D translation; roll and pitch untouched). With scale fixed to 1 it is the GA-Rigid
//! transform used between chunks.

use crate::rotation::rot_z;
use crate::{Sim3, Vec3};
use serde::{Deserialize, Serialize};

/// `p ↦ s·R_z(yaw)·p + t`. Keeps the world's up direction: it never tilts a reconstruction.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GaSim {
    pub s: f64,
    /// Radians, counter-clockwise about +z (ENU).
    pub yaw: f64,
    pub t: Vec3,
}

impl Default for GaSim {
    fn default() -> Self {
        Self::identity()
    }
}

impl GaSim {
    pub fn identity() -> Self {
        Self {
            s: 1.0,
            yaw: 0.0,
            t: Vec3::zeros(),
        }
    }

    pub fn new(s: f64, yaw: f64, t: Vec3) -> Self {
        Self { s, yaw, t }
    }

    /// A GA-Rigid transform: yaw + translation, unit scale.
    pub fn rigid(yaw: f64, t: Vec3) -> Self {
        Self { s: 1.0, yaw, t }
    }

    pub fn apply(&self, p: &Vec3) -> Vec3 {
        self.s * (rot_z(self.yaw) * p) + self.t
    }

    /// `self ∘ other`: apply `other` first. The set is closed under composition.
    pub fn compose(&self, other: &GaSim) -> GaSim {
        GaSim {
            s: self.s * other.s,
            yaw: wrap_angle(self.yaw + other.yaw),
            t: self.s * (rot_z(self.yaw) * other.t) + self.t,
        }
    }

    pub fn inverse(&self) -> GaSim {
        let inv_s = 1.0 / self.s;
        GaSim {
            s: inv_s,
            yaw: wrap_angle(-self.yaw),
            t: -(inv_s * (rot_z(-self.yaw) * self.t)),
        }
    }

    pub fn to_sim3(&self) -> Sim3 {
        Sim3::new(self.s, rot_z(self.yaw), self.t)
    }
}

impl From<GaSim> for Sim3 {
    fn from(g: GaSim) -> Sim3 {
        g.to_sim3()
    }
}

/// Wrap an angle to (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut x = a.rem_euclid(two_pi);
    if x > std::f64::consts::PI {
        x -= two_pi;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn gasim_strategy() -> impl Strategy<Value = GaSim> {
        (
            0.05f64..20.0,
            -10.0f64..10.0,
            prop::array::uniform3(-1e3f64..1e3),
        )
            .prop_map(|(s, y, t)| GaSim::new(s, y, Vec3::from(t)))
    }

    proptest! {
        #[test]
        fn inverse_undoes(a in gasim_strategy(), p in prop::array::uniform3(-1e3f64..1e3)) {
            let p = Vec3::from(p);
            prop_assert!((a.inverse().apply(&a.apply(&p)) - p).norm() < 1e-7);
        }

        #[test]
        fn compose_matches_sequential_application(a in gasim_strategy(), b in gasim_strategy(),
                                                  p in prop::array::uniform3(-1e3f64..1e3)) {
            let p = Vec3::from(p);
            let rhs = a.apply(&b.apply(&p));
            prop_assert!((a.compose(&b).apply(&p) - rhs).norm() < 1e-6 * (1.0 + rhs.norm()));
        }

        #[test]
        fn agrees_with_its_sim3_and_keeps_up(a in gasim_strategy(), p in prop::array::uniform3(-1e3f64..1e3)) {
            let p = Vec3::from(p);
            let m = a.to_sim3();
            prop_assert!((m.apply(&p) - a.apply(&p)).norm() < 1e-9 * (1.0 + p.norm()));
            let up = m.r * Vec3::z();
            prop_assert!((up - Vec3::z()).norm() < 1e-12);
        }
    }

    #[test]
    fn wrap_angle_range() {
        assert!((wrap_angle(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_angle(-0.5) + 0.5).abs() < 1e-15);
    }
}
