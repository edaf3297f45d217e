//! `points.copc.laz`: the fused cloud as a Cloud Optimized Point Cloud beside `points.laz`,
//! for viewers that stream it over HTTP (the octree and its levels: `geoff3d_io::copc`).

use super::heights::{las_wkt, Heights, VerticalCrs};
use crate::error::SlrfError;
use geoff3d_core::utm::UtmZone;
use geoff3d_core::Geodetic;
use geoff3d_io::copc::CopcSummary;
use geoff3d_io::ply::PointCloud;
use serde::{Deserialize, Serialize};
use std::path::Path;

pub const COPC_FILE: &str = "points.copc.laz";

/// What report.json says of the COPC file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CopcReport {
    pub file: String,
    pub epsg: u32,
    pub points: u64,
    pub nodes: usize,
    /// Octree levels 0..=deepest_level hold points.
    pub deepest_level: u32,
    /// Point spacing of the root level (m); each level halves it.
    pub root_spacing_m: f64,
    /// What the heights are measured from; the vertical CRS in the WKT, when it names one.
    pub heights: String,
    pub vertical_epsg: Option<u16>,
    pub bytes: u64,
}

/// Writes `points.copc.laz` into `out_dir` from the fused cloud (local ENU about `origin`),
/// reusing its UTM coordinates when the caller has them (as written to points.laz).
pub fn write_point_copc(
    out_dir: &Path,
    cloud: &PointCloud,
    utm: Option<&[[f64; 3]]>,
    origin: Geodetic,
    heights: &Heights,
) -> Result<CopcReport, SlrfError> {
    let path = out_dir.join(COPC_FILE);
    let zone = UtmZone::for_position(origin.lat, origin.lon);
    let converted;
    let utm = match utm {
        Some(u) if u.len() == cloud.len() => u,
        _ => {
            converted = geoff3d_io::las::cloud_to_utm(&path, cloud, origin, &[cloud.len()])?.1;
            &converted
        }
    };
    let wkt = las_wkt(zone, heights.vertical);
    let s = geoff3d_io::copc::write_copc(&path, utm, cloud.colors.as_deref(), &wkt)?;
    Ok(copc_report(&s, zone, heights))
}

/// What report.json says of a COPC file written in `zone` with `heights`.
pub fn copc_report(s: &CopcSummary, zone: UtmZone, heights: &Heights) -> CopcReport {
    CopcReport {
        file: COPC_FILE.into(),
        epsg: zone.epsg(),
        points: s.points,
        nodes: s.nodes,
        deepest_level: s.deepest_level,
        root_spacing_m: s.root_spacing,
        heights: heights.text.clone(),
        // LAS WKT1 can only name the sea-level datum (module heights).
        vertical_epsg: heights
            .vertical
            .filter(|v| *v == VerticalCrs::MeanSeaLevel)
            .map(VerticalCrs::geotiff_code),
        bytes: s.bytes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maps::{write_dsm, MapInputs, MapSettings};

    fn cloud() -> PointCloud {
        let points: Vec<[f64; 3]> = (0..40_000)
            .map(|i| {
                let (x, y) = ((i % 200) as f64 * 0.5, (i / 200) as f64 * 0.5);
                [x, y, 3.0 * (x / 20.0).sin()]
            })
            .collect();
        let colors = Some(vec![[120, 130, 140]; points.len()]);
        PointCloud {
            points,
            colors,
            ..Default::default()
        }
    }

    /// The heights' vertical CRS reaches the files: the DSM's GeoKeys (both kinds) and the
    /// COPC's WKT (sea level only; WKT1 cannot say "ellipsoidal").
    #[test]
    fn the_vertical_crs_is_recorded_where_the_format_can_say_it() {
        let dir = tempfile::tempdir().unwrap();
        let origin = Geodetic::new(45.03, 7.62, 300.0);
        let cloud = cloud();
        for (vertical, dsm_code, copc_code) in [
            (Some(VerticalCrs::MeanSeaLevel), Some(5714), Some(5714)),
            (Some(VerticalCrs::Ellipsoidal), Some(4979), None),
            (None, None, None),
        ] {
            let heights = Heights {
                text: "test heights".into(),
                vertical,
            };
            let inputs = MapInputs {
                cloud: &cloud,
                utm: crate::maps::UtmCloud::Convert,
                cameras: &[],
                origin,
                voxel: 0.5,
                heights: &heights,
            };
            let settings = MapSettings {
                dsm_resolution: Some(1.0),
                ..MapSettings::default()
            };
            let dsm = write_dsm(dir.path(), inputs, &settings).unwrap();
            assert_eq!(dsm.report.vertical_epsg, dsm_code);
            let (grid, _) = geoff3d_io::cog::read_geotiff(&dir.path().join("dsm.tif")).unwrap();
            assert_eq!(grid.vertical_epsg, dsm_code);

            let report = write_point_copc(dir.path(), &cloud, None, origin, &heights).unwrap();
            assert_eq!(report.vertical_epsg, copc_code);
            assert_eq!(report.points, 40_000);
            let file = geoff3d_io::copc::read_copc(&dir.path().join(COPC_FILE)).unwrap();
            assert_eq!(file.wkt.contains("\"5714\""), copc_code.is_some());
            assert!(file.wkt.contains("\"EPSG\",\"32632\""));
        }
    }
}
