//! WGS84 → UTM (and back) with the Krüger n-series to sixth order (Karney 2011), accurate to
//! well below a millimetre inside a zone. Used at export time only; everything internal stays
//! in local ENU.

use crate::geodesy::{Geodetic, WGS84_A, WGS84_F};
use serde::{Deserialize, Serialize};

const K0: f64 = 0.9996;
const FALSE_EASTING: f64 = 500_000.0;
const FALSE_NORTHING_SOUTH: f64 = 10_000_000.0;

/// A UTM zone: number 1–60 and hemisphere.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct UtmZone {
    pub number: u8,
    pub north: bool,
}

impl UtmZone {
    /// The standard zone of a position, with the Norway (32V) and Svalbard (31X–37X) exceptions.
    pub fn for_position(lat: f64, lon: f64) -> UtmZone {
        let lon = (lon + 180.0).rem_euclid(360.0) - 180.0;
        let mut number = (((lon + 180.0) / 6.0).floor() as i32 + 1).clamp(1, 60) as u8;
        if (56.0..64.0).contains(&lat) && (3.0..12.0).contains(&lon) {
            number = 32;
        }
        if (72.0..=84.0).contains(&lat) && (0.0..42.0).contains(&lon) {
            number = match lon {
                l if l < 9.0 => 31,
                l if l < 21.0 => 33,
                l if l < 33.0 => 35,
                _ => 37,
            };
        }
        UtmZone {
            number,
            north: lat >= 0.0,
        }
    }

    /// Central meridian (degrees).
    pub fn central_meridian(&self) -> f64 {
        -183.0 + 6.0 * self.number as f64
    }

    /// EPSG code of "WGS 84 / UTM zone N{N|S}" (326NN north, 327NN south).
    pub fn epsg(&self) -> u32 {
        (if self.north { 32600 } else { 32700 }) + self.number as u32
    }

    /// The zone of an EPSG code of "WGS 84 / UTM zone …" (32601–32660, 32701–32760).
    pub fn from_epsg(epsg: u32) -> Option<UtmZone> {
        let (north, number) = match epsg {
            32601..=32660 => (true, epsg - 32600),
            32701..=32760 => (false, epsg - 32700),
            _ => return None,
        };
        Some(UtmZone {
            number: number as u8,
            north,
        })
    }

    /// OGC WKT (version 1) of the zone, as recorded in LAS files.
    pub fn wkt(&self) -> String {
        let hemi = if self.north { "N" } else { "S" };
        let fnorth = if self.north {
            0.0
        } else {
            FALSE_NORTHING_SOUTH
        };
        format!(
            "PROJCS[\"WGS 84 / UTM zone {n}{hemi}\",GEOGCS[\"WGS 84\",DATUM[\"WGS_1984\",SPHEROID[\"WGS 84\",6378137,298.257223563,AUTHORITY[\"EPSG\",\"7030\"]],AUTHORITY[\"EPSG\",\"6326\"]],PRIMEM[\"Greenwich\",0,AUTHORITY[\"EPSG\",\"8901\"]],UNIT[\"degree\",0.0174532925199433,AUTHORITY[\"EPSG\",\"9122\"]],AUTHORITY[\"EPSG\",\"4326\"]],PROJECTION[\"Transverse_Mercator\"],PARAMETER[\"latitude_of_origin\",0],PARAMETER[\"central_meridian\",{cm}],PARAMETER[\"scale_factor\",0.9996],PARAMETER[\"false_easting\",500000],PARAMETER[\"false_northing\",{fnorth}],UNIT[\"metre\",1,AUTHORITY[\"EPSG\",\"9001\"]],AXIS[\"Easting\",EAST],AXIS[\"Northing\",NORTH],AUTHORITY[\"EPSG\",\"{epsg}\"]]",
            n = self.number,
            cm = self.central_meridian(),
            epsg = self.epsg()
        )
    }

    /// The zone with heights above mean sea level (EPSG:5714, "MSL height", the vertical CRS
    /// for a sea-level height whose geoid is not named), as an OGC WKT1 compound CRS.
    pub fn wkt_with_msl_height(&self) -> String {
        format!(
            "COMPD_CS[\"WGS 84 / UTM zone {n}{hemi} + MSL height\",{horizontal},VERT_CS[\"MSL height\",VERT_DATUM[\"Mean Sea Level\",2005,AUTHORITY[\"EPSG\",\"5100\"]],UNIT[\"metre\",1,AUTHORITY[\"EPSG\",\"9001\"]],AXIS[\"Gravity-related height\",UP],AUTHORITY[\"EPSG\",\"5714\"]]]",
            n = self.number,
            hemi = if self.north { "N" } else { "S" },
            horizontal = self.wkt()
        )
    }
}

/// Easting/northing (m) in a zone.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Utm {
    pub zone: UtmZone,
    pub easting: f64,
    pub northing: f64,
}

struct Series {
    a_rect: f64,
    e: f64,
    alpha: [f64; 6],
    beta: [f64; 6],
}

fn series() -> Series {
    let n = WGS84_F / (2.0 - WGS84_F);
    let (n2, n3) = (n * n, n * n * n);
    let (n4, n5, n6) = (n2 * n2, n2 * n3, n3 * n3);
    let a_rect = WGS84_A / (1.0 + n) * (1.0 + n2 / 4.0 + n4 / 64.0 + n6 / 256.0);
    let alpha = [
        n / 2.0 - 2.0 / 3.0 * n2 + 5.0 / 16.0 * n3 + 41.0 / 180.0 * n4 - 127.0 / 288.0 * n5
            + 7891.0 / 37800.0 * n6,
        13.0 / 48.0 * n2 - 3.0 / 5.0 * n3 + 557.0 / 1440.0 * n4 + 281.0 / 630.0 * n5
            - 1983433.0 / 1935360.0 * n6,
        61.0 / 240.0 * n3 - 103.0 / 140.0 * n4 + 15061.0 / 26880.0 * n5 + 167603.0 / 181440.0 * n6,
        49561.0 / 161280.0 * n4 - 179.0 / 168.0 * n5 + 6601661.0 / 7257600.0 * n6,
        34729.0 / 80640.0 * n5 - 3418889.0 / 1995840.0 * n6,
        212378941.0 / 319334400.0 * n6,
    ];
    let beta = [
        n / 2.0 - 2.0 / 3.0 * n2 + 37.0 / 96.0 * n3 - 1.0 / 360.0 * n4 - 81.0 / 512.0 * n5
            + 96199.0 / 604800.0 * n6,
        1.0 / 48.0 * n2 + 1.0 / 15.0 * n3 - 437.0 / 1440.0 * n4 + 46.0 / 105.0 * n5
            - 1118711.0 / 3870720.0 * n6,
        17.0 / 480.0 * n3 - 37.0 / 840.0 * n4 - 209.0 / 4480.0 * n5 + 5569.0 / 90720.0 * n6,
        4397.0 / 161280.0 * n4 - 11.0 / 504.0 * n5 - 830251.0 / 7257600.0 * n6,
        4583.0 / 161280.0 * n5 - 108847.0 / 3991680.0 * n6,
        20648693.0 / 638668800.0 * n6,
    ];
    let e = (WGS84_F * (2.0 - WGS84_F)).sqrt();
    Series {
        a_rect,
        e,
        alpha,
        beta,
    }
}

/// Project a geodetic position into its standard zone.
pub fn to_utm(g: &Geodetic) -> Utm {
    to_utm_in_zone(g, UtmZone::for_position(g.lat, g.lon))
}

/// Project into a given zone (a whole survey goes into the zone of its origin, even where it
/// crosses a zone boundary).
pub fn to_utm_in_zone(g: &Geodetic, zone: UtmZone) -> Utm {
    let s = series();
    let phi = g.lat.to_radians();
    let dlon = (g.lon - zone.central_meridian()).to_radians();
    let dlon =
        (dlon + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    let sphi = phi.sin();
    let t = (sphi.atanh() - s.e * (s.e * sphi).atanh()).sinh();
    let xi_p = t.atan2(dlon.cos());
    let eta_p = (dlon.sin() / (1.0 + t * t).sqrt()).atanh();
    let mut xi = xi_p;
    let mut eta = eta_p;
    for (j, a) in s.alpha.iter().enumerate() {
        let k = 2.0 * (j as f64 + 1.0);
        xi += a * (k * xi_p).sin() * (k * eta_p).cosh();
        eta += a * (k * xi_p).cos() * (k * eta_p).sinh();
    }
    let easting = FALSE_EASTING + K0 * s.a_rect * eta;
    let mut northing = K0 * s.a_rect * xi;
    if !zone.north {
        northing += FALSE_NORTHING_SOUTH;
    }
    Utm {
        zone,
        easting,
        northing,
    }
}

/// Inverse projection (ellipsoidal height is passed through unchanged).
pub fn from_utm(u: &Utm, h: f64) -> Geodetic {
    let s = series();
    let northing = if u.zone.north {
        u.northing
    } else {
        u.northing - FALSE_NORTHING_SOUTH
    };
    let xi = northing / (K0 * s.a_rect);
    let eta = (u.easting - FALSE_EASTING) / (K0 * s.a_rect);
    let mut xi_p = xi;
    let mut eta_p = eta;
    for (j, b) in s.beta.iter().enumerate() {
        let k = 2.0 * (j as f64 + 1.0);
        xi_p -= b * (k * xi).sin() * (k * eta).cosh();
        eta_p -= b * (k * xi).cos() * (k * eta).sinh();
    }
    // Conformal latitude χ, then geodetic latitude by Newton on τ = tan φ (Karney 2011, eq. 19–21).
    let tau_p = xi_p.sin() / (eta_p.sinh().powi(2) + xi_p.cos().powi(2)).sqrt();
    let e = s.e;
    let e2 = e * e;
    let mut tau = tau_p;
    for _ in 0..8 {
        let sigma = (e * (e * tau / (1.0 + tau * tau).sqrt()).atanh()).sinh();
        let tp = tau * (1.0 + sigma * sigma).sqrt() - sigma * (1.0 + tau * tau).sqrt();
        let dtau = (tau_p - tp) / (1.0 + tp * tp).sqrt() * (1.0 + (1.0 - e2) * tau * tau)
            / ((1.0 - e2) * (1.0 + tau * tau).sqrt());
        tau += dtau;
        if dtau.abs() < 1e-15 {
            break;
        }
    }
    let lat = tau.atan().to_degrees();
    let lon = u.zone.central_meridian() + eta_p.sinh().atan2(xi_p.cos()).to_degrees();
    Geodetic::new(lat, lon, h)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn epsg_codes_round_trip() {
        for number in [1u8, 32, 60] {
            for north in [true, false] {
                let z = UtmZone { number, north };
                assert_eq!(UtmZone::from_epsg(z.epsg()), Some(z));
            }
        }
        assert_eq!(UtmZone::from_epsg(4326), None);
        assert_eq!(UtmZone::from_epsg(32661), None);
    }

    #[test]
    fn zones_and_exceptions() {
        assert_eq!(
            UtmZone::for_position(45.03, 7.62),
            UtmZone {
                number: 32,
                north: true
            }
        );
        assert_eq!(UtmZone::for_position(60.0, 5.0).number, 32); // Norway
        assert_eq!(UtmZone::for_position(78.0, 15.0).number, 33); // Svalbard
        assert_eq!(
            UtmZone::for_position(-33.9, 151.2),
            UtmZone {
                number: 56,
                north: false
            }
        );
        assert_eq!(UtmZone::for_position(45.0, 7.62).epsg(), 32632);
        assert_eq!(UtmZone::for_position(-1.0, -80.0).epsg(), 32717);
    }

    #[test]
    fn central_meridian_is_at_false_easting() {
        let u = to_utm(&Geodetic::new(0.0, 9.0, 0.0));
        assert!((u.easting - 500_000.0).abs() < 1e-6 && u.northing.abs() < 1e-6);
    }

    proptest! {
        #[test]
        fn round_trip(lat in -80.0f64..84.0, lon in -180.0f64..180.0) {
            let g = Geodetic::new(lat, lon, 0.0);
            let u = to_utm(&g);
            let back = from_utm(&u, 0.0);
            prop_assert!((back.lat - lat).abs() < 1e-9, "{} {}", back.lat, lat);
            prop_assert!((back.lon - lon).abs() < 1e-9, "{} {}", back.lon, lon);
        }
    }
}
