//! Similarity transforms (uniform scale, rotation, translation) and the Umeyama estimator.

use crate::{Mat3, Mat4, Se3, Vec3};
use serde::{Deserialize, Serialize};

/// A similarity `p ↦ s·R·p + t`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sim3 {
    pub s: f64,
    pub r: Mat3,
    pub t: Vec3,
}

impl Default for Sim3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Sim3 {
    pub fn identity() -> Self {
        Self {
            s: 1.0,
            r: Mat3::identity(),
            t: Vec3::zeros(),
        }
    }

    pub fn new(s: f64, r: Mat3, t: Vec3) -> Self {
        Self { s, r, t }
    }

    pub fn from_se3(x: &Se3) -> Self {
        Self {
            s: 1.0,
            r: x.r,
            t: x.t,
        }
    }

    /// `self ∘ other`: apply `other` first.
    pub fn compose(&self, other: &Sim3) -> Sim3 {
        Sim3 {
            s: self.s * other.s,
            r: self.r * other.r,
            t: self.s * (self.r * other.t) + self.t,
        }
    }

    pub fn inverse(&self) -> Sim3 {
        let rt = self.r.transpose();
        let inv_s = 1.0 / self.s;
        Sim3 {
            s: inv_s,
            r: rt,
            t: -(inv_s * (rt * self.t)),
        }
    }

    pub fn apply(&self, p: &Vec3) -> Vec3 {
        self.s * (self.r * p) + self.t
    }

    /// Map a camera-to-world pose through the similarity: the centre moves with the full
    /// transform, the orientation with the rotation only (scale does not change axes).
    pub fn apply_pose(&self, c2w: &Se3) -> Se3 {
        Se3 {
            r: self.r * c2w.r,
            t: self.apply(&c2w.t),
        }
    }

    pub fn to_matrix4(&self) -> Mat4 {
        let mut m = Mat4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&(self.r * self.s));
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.t);
        m
    }

    pub fn is_finite(&self) -> bool {
        self.s.is_finite() && self.r.iter().chain(self.t.iter()).all(|x| x.is_finite())
    }
}

/// Least-squares similarity (or rigid transform when `with_scale` is false) mapping `src` onto
/// `dst` (Umeyama 1991): SVD of the cross-covariance with the reflection fix,
/// scale = trace(D·S)/σ²_src. Needs ≥ 3 non-collinear pairs; returns `None` otherwise.
pub fn umeyama(src: &[Vec3], dst: &[Vec3], with_scale: bool) -> Option<Sim3> {
    let n = src.len();
    if n < 3 || n != dst.len() {
        return None;
    }
    let nf = n as f64;
    let mu_s = src.iter().sum::<Vec3>() / nf;
    let mu_d = dst.iter().sum::<Vec3>() / nf;
    let mut cov = Mat3::zeros();
    let mut var_s = 0.0;
    for (a, b) in src.iter().zip(dst) {
        let da = a - mu_s;
        let db = b - mu_d;
        cov += db * da.transpose();
        var_s += da.norm_squared();
    }
    cov /= nf;
    var_s /= nf;
    if !(var_s > 1e-18) || !cov.iter().all(|x| x.is_finite()) {
        return None;
    }
    let svd = cov.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let sv = svd.singular_values;
    // Rank check: collinear or coincident points leave the rotation undetermined.
    if sv[1] <= 1e-12 * sv[0].max(1e-300) {
        return None;
    }
    let mut d = Vec3::new(1.0, 1.0, 1.0);
    if u.determinant() * v_t.determinant() < 0.0 {
        d[2] = -1.0;
    }
    let r = u * Mat3::from_diagonal(&d) * v_t;
    let s = if with_scale { sv.dot(&d) / var_s } else { 1.0 };
    let t = mu_d - s * (r * mu_s);
    let out = Sim3 { s, r, t };
    out.is_finite().then_some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::exp_so3;
    use proptest::prelude::*;

    fn sim3_strategy() -> impl Strategy<Value = Sim3> {
        (
            0.05f64..20.0,
            prop::array::uniform3(-3.0f64..3.0),
            prop::array::uniform3(-1e3f64..1e3),
        )
            .prop_map(|(s, w, t)| Sim3::new(s, exp_so3(&Vec3::from(w)), Vec3::from(t)))
    }

    proptest! {
        #[test]
        fn inverse_undoes(a in sim3_strategy(), p in prop::array::uniform3(-1e3f64..1e3)) {
            let p = Vec3::from(p);
            prop_assert!((a.inverse().apply(&a.apply(&p)) - p).norm() < 1e-7);
        }

        #[test]
        fn compose_matches_sequential_application(a in sim3_strategy(), b in sim3_strategy(),
                                                  p in prop::array::uniform3(-1e3f64..1e3)) {
            let p = Vec3::from(p);
            let lhs = a.compose(&b).apply(&p);
            let rhs = a.apply(&b.apply(&p));
            prop_assert!((lhs - rhs).norm() < 1e-6 * (1.0 + rhs.norm()));
        }

        #[test]
        fn matrix_form_agrees(a in sim3_strategy(), p in prop::array::uniform3(-1e3f64..1e3)) {
            let p = Vec3::from(p);
            let h = a.to_matrix4() * nalgebra::Vector4::new(p.x, p.y, p.z, 1.0);
            prop_assert!((h.xyz() - a.apply(&p)).norm() < 1e-7 * (1.0 + h.norm()));
        }

        #[test]
        fn umeyama_recovers_exact_similarity(a in sim3_strategy(),
                                             pts in prop::collection::vec(prop::array::uniform3(-100.0f64..100.0), 4..40)) {
            let src: Vec<Vec3> = pts.iter().map(|p| Vec3::from(*p)).collect();
            let dst: Vec<Vec3> = src.iter().map(|p| a.apply(p)).collect();
            if let Some(est) = umeyama(&src, &dst, true) {
                prop_assert!((est.s - a.s).abs() < 1e-6 * a.s);
                prop_assert!((est.r - a.r).norm() < 1e-6);
                for (p, q) in src.iter().zip(&dst) {
                    prop_assert!((est.apply(p) - q).norm() < 1e-6 * (1.0 + q.norm()));
                }
            }
        }
    }

    #[test]
    fn umeyama_refuses_degenerate_input() {
        let line: Vec<Vec3> = (0..10).map(|i| Vec3::new(i as f64, 0.0, 0.0)).collect();
        assert!(umeyama(&line, &line, true).is_none());
        assert!(umeyama(&line[..2], &line[..2], true).is_none());
    }

    #[test]
    fn umeyama_handles_reflection_without_returning_one() {
        let src = vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, 0.0, 1.0),
        ];
        let dst: Vec<Vec3> = src.iter().map(|p| Vec3::new(p.x, p.y, -p.z)).collect();
        let est = umeyama(&src, &dst, true).unwrap();
        assert!((est.r.determinant() - 1.0).abs() < 1e-12);
    }
}
