//! What a run's heights are measured from, for report.json and for the vertical CRS that the
//! GeoTIFFs and the LAZ files record where it is known.
//!
//! The heights are the views' altitude source carried through the reconstruction (no geoid
//! model is applied): WGS 84 ellipsoidal heights stay ellipsoidal, sea-level heights stay
//! sea-level heights on whatever geoid the source used. So a vertical CRS is recorded only for
//! those two: EPSG:4979 in the GeoTIFF keys for ellipsoidal heights (GDAL reads it as the
//! ellipsoidal third axis), EPSG:5714 "MSL height" for sea-level heights whose geoid is not
//! named (the GeoTIFF key, and a compound WKT in the LAZ files). LAS's WKT1 has no way to say
//! "ellipsoidal height", so ellipsoidal LAZ files carry the horizontal CRS only; the report
//! says what the heights are in every case.

use geoff3d_core::utm::UtmZone;
use geoff3d_io::scene::AltitudeKind;
use serde::{Deserialize, Serialize};

/// A vertical CRS the maps can record.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum VerticalCrs {
    /// WGS 84 ellipsoidal height.
    Ellipsoidal,
    /// Height above mean sea level, geoid not named (EPSG:5714).
    MeanSeaLevel,
}

impl VerticalCrs {
    /// The GeoTIFF VerticalGeoKey value.
    pub fn geotiff_code(self) -> u16 {
        match self {
            VerticalCrs::Ellipsoidal => 4979,
            VerticalCrs::MeanSeaLevel => 5714,
        }
    }

    pub fn from_geotiff_code(code: u16) -> Option<VerticalCrs> {
        [VerticalCrs::Ellipsoidal, VerticalCrs::MeanSeaLevel]
            .into_iter()
            .find(|v| v.geotiff_code() == code)
    }
}

/// The OGC WKT a LAS/LAZ file records for `zone` with these heights.
pub fn las_wkt(zone: UtmZone, vertical: Option<VerticalCrs>) -> String {
    match vertical {
        Some(VerticalCrs::MeanSeaLevel) => zone.wkt_with_msl_height(),
        _ => zone.wkt(),
    }
}

/// What a run's heights are: words for the report, and the vertical CRS when known.
#[derive(Clone, Debug, PartialEq)]
pub struct Heights {
    pub text: String,
    pub vertical: Option<VerticalCrs>,
}

impl Heights {
    /// Heights of unknown reference (e.g. a run recorded before they were reported).
    pub fn unknown(text: &str) -> Heights {
        Heights {
            text: text.to_string(),
            vertical: None,
        }
    }
}

/// The heights as report.json records them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeightsReport {
    pub text: String,
    /// EPSG code of the vertical CRS (the GeoTIFF key's value), when known.
    pub vertical_epsg: Option<u16>,
}

impl From<&Heights> for HeightsReport {
    fn from(h: &Heights) -> Self {
        HeightsReport {
            text: h.text.clone(),
            vertical_epsg: h.vertical.map(VerticalCrs::geotiff_code),
        }
    }
}

impl From<&HeightsReport> for Heights {
    fn from(r: &HeightsReport) -> Self {
        Heights {
            text: r.text.clone(),
            vertical: r.vertical_epsg.and_then(VerticalCrs::from_geotiff_code),
        }
    }
}

/// The heights of a scene's outputs, from its views' altitude sources (the same for every
/// view, or the datum is unknown).
pub fn height_reference(kinds: impl Iterator<Item = Option<AltitudeKind>>) -> Heights {
    let mut kinds = kinds.peekable();
    let first = kinds.peek().copied().flatten();
    let same = kinds.all(|k| k == first);
    let (text, vertical) = match (same, first) {
        (true, Some(AltitudeKind::Ellipsoidal)) => (
            "WGS 84 ellipsoidal height (m)",
            Some(VerticalCrs::Ellipsoidal),
        ),
        (true, Some(AltitudeKind::Amsl)) => (
            "height above mean sea level (orthometric, on the source's geoid) (m)",
            Some(VerticalCrs::MeanSeaLevel),
        ),
        (true, Some(AltitudeKind::Barometric)) => (
            "barometric altitude of the drone (nominal take-off height plus climb), not a \
             geodetic height (m)",
            None,
        ),
        (true, Some(AltitudeKind::Unknown)) => (
            "EXIF GPS altitude: nominally above sea level, vertical datum not stated (m)",
            None,
        ),
        (true, Some(AltitudeKind::Local)) => (
            "the scene origin's height (scene.json, datum not stated there) plus the local up \
             axis (m)",
            None,
        ),
        _ => (
            "unknown: the views' altitude sources differ or are not recorded",
            None,
        ),
    };
    Heights {
        text: text.into(),
        vertical,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_vertical_crs_only_where_the_source_names_one() {
        let one = |k| height_reference([Some(k), Some(k)].into_iter()).vertical;
        assert_eq!(
            one(AltitudeKind::Ellipsoidal),
            Some(VerticalCrs::Ellipsoidal)
        );
        assert_eq!(one(AltitudeKind::Amsl), Some(VerticalCrs::MeanSeaLevel));
        assert_eq!(one(AltitudeKind::Unknown), None);
        assert_eq!(one(AltitudeKind::Barometric), None);
        let mixed = [Some(AltitudeKind::Amsl), Some(AltitudeKind::Ellipsoidal)];
        assert_eq!(height_reference(mixed.into_iter()).vertical, None);
        for v in [VerticalCrs::Ellipsoidal, VerticalCrs::MeanSeaLevel] {
            assert_eq!(VerticalCrs::from_geotiff_code(v.geotiff_code()), Some(v));
        }
        let zone = UtmZone::from_epsg(32632).unwrap();
        assert!(las_wkt(zone, Some(VerticalCrs::MeanSeaLevel)).ends_with("\"5714\"]]]"));
        assert_eq!(las_wkt(zone, Some(VerticalCrs::Ellipsoidal)), zone.wkt());
    }
}
