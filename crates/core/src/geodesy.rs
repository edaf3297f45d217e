//! WGS84 geodesy: geodetic ↔ ECEF ↔ local east-north-up, all in f64.

use crate::{Mat3, Vec3};
use serde::{Deserialize, Serialize};

/// WGS84 semi-major axis (m).
pub const WGS84_A: f64 = 6_378_137.0;
/// WGS84 flattening.
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;

fn e2() -> f64 {
    WGS84_F * (2.0 - WGS84_F)
}

/// Geodetic position on WGS84: latitude and longitude in degrees, ellipsoidal height in metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Geodetic {
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
}

/// Earth-centred, earth-fixed cartesian coordinates (m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ecef(pub Vec3);

impl Geodetic {
    pub fn new(lat: f64, lon: f64, h: f64) -> Self {
        Self { lat, lon, h }
    }

    pub fn is_valid(&self) -> bool {
        self.lat.is_finite()
            && self.lon.is_finite()
            && self.h.is_finite()
            && self.lat.abs() <= 90.0
            && self.lon.abs() <= 360.0
    }

    pub fn to_ecef(&self) -> Ecef {
        let (sl, cl) = self.lat.to_radians().sin_cos();
        let (so, co) = self.lon.to_radians().sin_cos();
        let n = WGS84_A / (1.0 - e2() * sl * sl).sqrt();
        Ecef(Vec3::new(
            (n + self.h) * cl * co,
            (n + self.h) * cl * so,
            (n * (1.0 - e2()) + self.h) * sl,
        ))
    }
}

impl Ecef {
    /// Exact closed-form inversion (Heikkinen 1982 / Zhu 1993), valid everywhere including the
    /// poles and the centre of the earth's neighbourhood used by aircraft.
    pub fn to_geodetic(&self) -> Geodetic {
        let (x, y, z) = (self.0.x, self.0.y, self.0.z);
        let a = WGS84_A;
        let e2 = e2();
        let b = a * (1.0 - WGS84_F);
        let ep2 = (a * a - b * b) / (b * b);
        let p = (x * x + y * y).sqrt();
        let lon = y.atan2(x);
        if p < 1e-9 {
            // On the polar axis.
            let lat = if z >= 0.0 { 90.0 } else { -90.0 };
            return Geodetic::new(lat, lon.to_degrees(), z.abs() - b);
        }
        let f = 54.0 * b * b * z * z;
        let g = p * p + (1.0 - e2) * z * z - e2 * (a * a - b * b);
        let c = e2 * e2 * f * p * p / (g * g * g);
        let s = (1.0 + c + (c * c + 2.0 * c).sqrt()).cbrt();
        let k = s + 1.0 + 1.0 / s;
        let pp = f / (3.0 * k * k * g * g);
        let q = (1.0 + 2.0 * e2 * e2 * pp).sqrt();
        let r0 = -(pp * e2 * p) / (1.0 + q)
            + (0.5 * a * a * (1.0 + 1.0 / q)
                - pp * (1.0 - e2) * z * z / (q * (1.0 + q))
                - 0.5 * pp * p * p)
                .max(0.0)
                .sqrt();
        let u = ((p - e2 * r0).powi(2) + z * z).sqrt();
        let v = ((p - e2 * r0).powi(2) + (1.0 - e2) * z * z).sqrt();
        let z0 = b * b * z / (a * v);
        let h = u * (1.0 - b * b / (a * v));
        let lat = (z + ep2 * z0).atan2(p);
        Geodetic::new(lat.to_degrees(), lon.to_degrees(), h)
    }
}

/// A local east-north-up frame tangent to the ellipsoid at `origin`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnuFrame {
    pub origin: Geodetic,
    origin_ecef: Vec3,
    /// Rows: east, north, up unit vectors in ECEF.
    ecef_to_enu: Mat3,
}

impl EnuFrame {
    pub fn new(origin: Geodetic) -> Self {
        let (sl, cl) = origin.lat.to_radians().sin_cos();
        let (so, co) = origin.lon.to_radians().sin_cos();
        let ecef_to_enu = Mat3::new(-so, co, 0.0, -sl * co, -sl * so, cl, cl * co, cl * so, sl);
        Self {
            origin,
            origin_ecef: origin.to_ecef().0,
            ecef_to_enu,
        }
    }

    pub fn ecef_to_enu(&self, p: &Ecef) -> Vec3 {
        self.ecef_to_enu * (p.0 - self.origin_ecef)
    }

    pub fn enu_to_ecef(&self, p: &Vec3) -> Ecef {
        Ecef(self.ecef_to_enu.transpose() * p + self.origin_ecef)
    }

    pub fn geodetic_to_enu(&self, g: &Geodetic) -> Vec3 {
        self.ecef_to_enu(&g.to_ecef())
    }

    pub fn enu_to_geodetic(&self, p: &Vec3) -> Geodetic {
        self.enu_to_ecef(p).to_geodetic()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn geodetic_ecef_round_trip(lat in -90.0f64..90.0, lon in -180.0f64..180.0, h in -500.0f64..20_000.0) {
            let g = Geodetic::new(lat, lon, h);
            let back = g.to_ecef().to_geodetic();
            prop_assert!((back.lat - lat).abs() < 1e-9);
            if lat.abs() < 89.9999 {
                prop_assert!((back.lon - lon).abs() < 1e-9);
            }
            prop_assert!((back.h - h).abs() < 1e-5);
        }

        #[test]
        fn enu_round_trip(lat in -80.0f64..80.0, lon in -180.0f64..180.0,
                          e in -5_000.0f64..5_000.0, n in -5_000.0f64..5_000.0, u in -200.0f64..2_000.0) {
            let frame = EnuFrame::new(Geodetic::new(lat, lon, 300.0));
            let p = Vec3::new(e, n, u);
            let back = frame.geodetic_to_enu(&frame.enu_to_geodetic(&p));
            prop_assert!((back - p).norm() < 1e-6);
        }
    }

    #[test]
    fn origin_maps_to_zero_and_up_is_up() {
        let frame = EnuFrame::new(Geodetic::new(45.03, 7.62, 349.5));
        assert!(frame.geodetic_to_enu(&frame.origin).norm() < 1e-9);
        let above = frame.geodetic_to_enu(&Geodetic::new(45.03, 7.62, 449.5));
        assert!((above - Vec3::new(0.0, 0.0, 100.0)).norm() < 1e-6);
    }
}
