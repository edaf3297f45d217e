//! Geodesy checked against PROJ (via pyproj) and pymap3d: values computed once by
//! scripts/make_geodesy_fixture.py and stored in tests/fixtures/geodesy_pyproj.json.

use geoff3d_core::utm::{from_utm, to_utm};
use geoff3d_core::{Ecef, EnuFrame, Geodetic, Vec3};
use serde_json::Value;

fn fixture() -> Value {
    serde_json::from_str(include_str!("fixtures/geodesy_pyproj.json")).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

#[test]
fn ecef_matches_proj() {
    for r in fixture()["positions"].as_array().unwrap() {
        let g = Geodetic::new(f(&r["lat"]), f(&r["lon"]), f(&r["h"]));
        let e = g.to_ecef().0;
        let want = Vec3::new(f(&r["ecef"][0]), f(&r["ecef"][1]), f(&r["ecef"][2]));
        assert!((e - want).norm() < 1e-6, "{g:?}: {e:?} vs {want:?}");
        let back = Ecef(want).to_geodetic();
        assert!(
            (back.lat - g.lat).abs() < 1e-10
                && (back.lon - g.lon).abs() < 1e-10
                && (back.h - g.h).abs() < 1e-6
        );
    }
}

#[test]
fn utm_matches_proj_to_a_tenth_of_a_millimetre() {
    for r in fixture()["positions"].as_array().unwrap() {
        let g = Geodetic::new(f(&r["lat"]), f(&r["lon"]), f(&r["h"]));
        if g.lat > 84.0 || g.lat < -80.0 {
            continue; // outside UTM's domain
        }
        let u = to_utm(&g);
        assert_eq!(
            u.zone.epsg() as u64,
            r["utm_epsg"].as_u64().unwrap(),
            "{g:?}"
        );
        let (e, n) = (f(&r["utm"][0]), f(&r["utm"][1]));
        assert!(
            (u.easting - e).abs() < 1e-4 && (u.northing - n).abs() < 1e-4,
            "{g:?}: {u:?} vs ({e}, {n})"
        );
        let back = from_utm(&u, g.h);
        assert!((back.lat - g.lat).abs() < 1e-9 && (back.lon - g.lon).abs() < 1e-9);
    }
}

#[test]
fn enu_matches_pymap3d() {
    for r in fixture()["enu"].as_array().unwrap() {
        let o = &r["origin"];
        let frame = EnuFrame::new(Geodetic::new(f(&o[0]), f(&o[1]), f(&o[2])));
        let p = &r["point"];
        let enu = frame.geodetic_to_enu(&Geodetic::new(f(&p[0]), f(&p[1]), f(&p[2])));
        let want = Vec3::new(f(&r["enu"][0]), f(&r["enu"][1]), f(&r["enu"][2]));
        assert!((enu - want).norm() < 1e-6, "{enu:?} vs {want:?}");
    }
}
