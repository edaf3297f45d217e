//! The flight-aligned frame (SPEC-SLRF §2): axis 0 along the main flight direction, axis 1
//! across it, origin at the median camera position.

use geoff3d_core::stats::median;
use serde::{Deserialize, Serialize};

/// A 2-D frame in the world XY plane.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FlightFrame {
    /// World XY of the frame origin.
    pub origin: [f64; 2],
    /// Unit along-track direction in world XY.
    pub along: [f64; 2],
}

impl FlightFrame {
    /// Cross-track axis: the left normal of the along-track axis.
    pub fn across(&self) -> [f64; 2] {
        [-self.along[1], self.along[0]]
    }

    /// World XY → flight frame.
    pub fn to_local(&self, p: [f64; 2]) -> [f64; 2] {
        let d = [p[0] - self.origin[0], p[1] - self.origin[1]];
        let c = self.across();
        [
            d[0] * self.along[0] + d[1] * self.along[1],
            d[0] * c[0] + d[1] * c[1],
        ]
    }

    /// Flight frame → world XY.
    pub fn to_world(&self, q: [f64; 2]) -> [f64; 2] {
        let c = self.across();
        [
            self.origin[0] + q[0] * self.along[0] + q[1] * c[0],
            self.origin[1] + q[0] * self.along[1] + q[1] * c[1],
        ]
    }

    /// Axis-aligned box of a world box's four corners in the flight frame.
    pub fn box_to_local(&self, b: [f64; 4]) -> [f64; 4] {
        let corners =
            [[b[0], b[1]], [b[2], b[1]], [b[0], b[3]], [b[2], b[3]]].map(|p| self.to_local(p));
        let mut out = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for c in corners {
            out[0] = out[0].min(c[0]);
            out[1] = out[1].min(c[1]);
            out[2] = out[2].max(c[0]);
            out[3] = out[3].max(c[1]);
        }
        out
    }
}

/// Top eigenvector of a symmetric 2×2 matrix [[a, b], [b, c]].
fn top_eigenvector(a: f64, b: f64, c: f64) -> Option<[f64; 2]> {
    let tr = a + c;
    let det = a * c - b * b;
    let disc = (0.25 * tr * tr - det).max(0.0).sqrt();
    let l1 = 0.5 * tr + disc;
    if !(l1 > 1e-18) {
        return None;
    }
    // (A − λ I) v = 0: pick the better-conditioned row.
    let v = if b.abs() > 1e-15 {
        if (l1 - a).abs() > (l1 - c).abs() {
            [b, l1 - a]
        } else {
            [l1 - c, b]
        }
    } else if a >= c {
        [1.0, 0.0]
    } else {
        [0.0, 1.0]
    };
    let n = (v[0] * v[0] + v[1] * v[1]).sqrt();
    (n > 0.0 && n.is_finite()).then(|| [v[0] / n, v[1] / n])
}

/// Estimate the flight frame from camera XY positions in acquisition order.
///
/// Main direction = top eigenvector of Σ u uᵀ over unit steps u between consecutive cameras
/// (sign-free, so serpentine strips agree), falling back to the principal axis of the
/// positions, then to east. Oriented so that it points from the first camera to the last.
pub fn estimate_flight_frame(xy: &[[f64; 2]]) -> FlightFrame {
    let xs: Vec<f64> = xy.iter().map(|p| p[0]).collect();
    let ys: Vec<f64> = xy.iter().map(|p| p[1]).collect();
    let origin = [median(&xs).unwrap_or(0.0), median(&ys).unwrap_or(0.0)];
    let (mut a, mut b, mut c) = (0.0, 0.0, 0.0);
    for w in xy.windows(2) {
        let d = [w[1][0] - w[0][0], w[1][1] - w[0][1]];
        let n = (d[0] * d[0] + d[1] * d[1]).sqrt();
        if n > 1e-8 && n.is_finite() {
            let u = [d[0] / n, d[1] / n];
            a += u[0] * u[0];
            b += u[0] * u[1];
            c += u[1] * u[1];
        }
    }
    let mut dir = top_eigenvector(a, b, c).or_else(|| {
        let (mut a, mut b, mut c) = (0.0, 0.0, 0.0);
        for p in xy {
            let d = [p[0] - origin[0], p[1] - origin[1]];
            a += d[0] * d[0];
            b += d[0] * d[1];
            c += d[1] * d[1];
        }
        top_eigenvector(a, b, c)
    });
    if let (Some(d), Some(first), Some(last)) = (dir.as_mut(), xy.first(), xy.last()) {
        if d[0] * (last[0] - first[0]) + d[1] * (last[1] - first[1]) < 0.0 {
            *d = [-d[0], -d[1]];
        }
    }
    FlightFrame {
        origin,
        along: dir.unwrap_or([1.0, 0.0]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serpentine_strips_give_the_strip_direction() {
        // Strips along a 30° heading, alternating direction, 10 m apart.
        let (s, c) = 30f64.to_radians().sin_cos();
        let mut xy = Vec::new();
        for strip in 0..4 {
            for i in 0..20 {
                let t = if strip % 2 == 0 {
                    i as f64
                } else {
                    19.0 - i as f64
                } * 5.0;
                let q = strip as f64 * 10.0;
                xy.push([t * c - q * s, t * s + q * c]);
            }
        }
        let f = estimate_flight_frame(&xy);
        assert!(
            (f.along[0].abs() - c).abs() < 0.02 && (f.along[1].abs() - s).abs() < 0.02,
            "{:?}",
            f.along
        );
        let l = f.to_local(xy[5]);
        let back = f.to_world(l);
        assert!((back[0] - xy[5][0]).abs() < 1e-9 && (back[1] - xy[5][1]).abs() < 1e-9);
    }

    #[test]
    fn degenerate_inputs_fall_back() {
        assert_eq!(
            estimate_flight_frame(&[[1.0, 1.0], [1.0, 1.0]]).along,
            [1.0, 0.0]
        );
        let f = estimate_flight_frame(&[[0.0, 0.0], [0.0, 5.0], [0.0, 10.0]]);
        assert!((f.along[1] - 1.0).abs() < 1e-12);
        // Oriented first → last.
        let f = estimate_flight_frame(&[[0.0, 10.0], [0.0, 5.0], [0.0, 0.0]]);
        assert!((f.along[1] + 1.0).abs() < 1e-12);
    }
}
