//! The COLMAP text writer checked against pycolmap, COLMAP's own reader.
//!
//! `tests/fixtures/colmap/` holds a small model (`input.json`: two cameras, four oblique and
//! near-nadir poses, one with yaw near 180°, three points), the three `.txt` files geoff3d wrote
//! from it, and `pycolmap.json`, what pycolmap read from those files. Regenerate with the
//! commands in `scripts/make_colmap_fixture.py`. pycolmap is not needed to run this test.

use geoff3d_core::rotation::c2w_from_yaw_pitch_roll_deg;
use geoff3d_core::{Mat3, Se3, Vec3};
use geoff3d_io::colmap::{
    encode_colmap_text, write_colmap_text, ColmapCamera, ColmapImage, ColmapModel, ColmapPoint,
};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;

fn fixture_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/colmap")
}

/// `input.json`: the model with poses as 4×4 camera-to-world rows.
#[derive(Serialize, Deserialize)]
struct Input {
    cameras: Vec<InputCamera>,
    images: Vec<InputImage>,
    points: Vec<InputPoint>,
}

#[derive(Serialize, Deserialize)]
struct InputCamera {
    id: u32,
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
}

#[derive(Serialize, Deserialize)]
struct InputImage {
    id: u32,
    camera_id: u32,
    name: String,
    c2w: [[f64; 4]; 4],
}

#[derive(Serialize, Deserialize)]
struct InputPoint {
    xyz: [f64; 3],
    rgb: [u8; 3],
    error: f64,
}

impl Input {
    fn to_model(&self) -> ColmapModel {
        ColmapModel {
            cameras: self
                .cameras
                .iter()
                .map(|c| ColmapCamera {
                    id: c.id,
                    width: c.width,
                    height: c.height,
                    fx: c.fx,
                    fy: c.fy,
                    cx: c.cx,
                    cy: c.cy,
                })
                .collect(),
            images: self
                .images
                .iter()
                .map(|im| ColmapImage {
                    id: im.id,
                    camera_id: im.camera_id,
                    name: im.name.clone(),
                    c2w: Se3::from_rows(&im.c2w),
                })
                .collect(),
            points: self
                .points
                .iter()
                .map(|p| ColmapPoint {
                    xyz: p.xyz,
                    rgb: p.rgb,
                    error: p.error,
                })
                .collect(),
        }
    }
}

/// `pycolmap.json`, written by `scripts/make_colmap_fixture.py`.
#[derive(Deserialize)]
struct Oracle {
    pycolmap_version: String,
    #[serde(rename = "num_points3D")]
    num_points3d: usize,
    cameras: BTreeMap<String, OracleCamera>,
    images: BTreeMap<String, OracleImage>,
    #[serde(rename = "points3D")]
    points3d: Vec<OraclePoint>,
}

#[derive(Deserialize)]
struct OracleCamera {
    model: String,
    width: u32,
    height: u32,
    params: Vec<f64>,
}

#[derive(Deserialize)]
struct OracleImage {
    name: String,
    camera_id: u32,
    cam_from_world_rotation: [[f64; 3]; 3],
    projection_center: [f64; 3],
}

#[derive(Deserialize)]
struct OraclePoint {
    id: u64,
    xyz: [f64; 3],
    color: [u8; 3],
    error: f64,
}

fn read_input() -> Input {
    let text = std::fs::read_to_string(fixture_dir().join("input.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

const TXT: [&str; 3] = ["cameras.txt", "images.txt", "points3D.txt"];

#[test]
fn writer_reproduces_the_committed_text_files() {
    let (cameras, images, points) = encode_colmap_text(&read_input().to_model());
    for (name, ours) in TXT.into_iter().zip([cameras, images, points]) {
        let committed = std::fs::read_to_string(fixture_dir().join(name)).unwrap();
        assert_eq!(ours, committed, "{name} differs from the fixture");
    }
}

#[test]
fn pycolmap_reads_back_our_poses_cameras_and_points() {
    let input = read_input();
    let text = std::fs::read_to_string(fixture_dir().join("pycolmap.json")).unwrap();
    let oracle: Oracle = serde_json::from_str(&text).unwrap();
    assert!(!oracle.pycolmap_version.is_empty());

    assert_eq!(oracle.cameras.len(), input.cameras.len());
    for c in &input.cameras {
        let o = &oracle.cameras[&c.id.to_string()];
        assert_eq!(o.model, "PINHOLE");
        assert_eq!((o.width, o.height), (c.width, c.height));
        // Same pixel-centre convention: cx/cy come back unchanged.
        assert_eq!(o.params, vec![c.fx, c.fy, c.cx, c.cy], "camera {}", c.id);
    }

    assert_eq!(oracle.images.len(), input.images.len());
    for im in &input.images {
        let o = &oracle.images[&im.id.to_string()];
        assert_eq!(o.name, im.name);
        assert_eq!(o.camera_id, im.camera_id);
        let c2w = Se3::from_rows(&im.c2w);
        let centre = Vec3::from(o.projection_center);
        assert!(
            (centre - c2w.t).abs().max() < 1e-9,
            "image {}: centre {centre:?} vs {:?}",
            im.id,
            c2w.t
        );
        let r = o.cam_from_world_rotation;
        let r = Mat3::from_fn(|i, j| r[i][j]);
        assert!(
            (r - c2w.r.transpose()).abs().max() < 1e-9,
            "image {}: cam_from_world is not the transpose of c2w",
            im.id
        );
    }

    assert_eq!(oracle.num_points3d, input.points.len());
    assert_eq!(oracle.points3d.len(), input.points.len());
    for (k, (o, p)) in oracle.points3d.iter().zip(&input.points).enumerate() {
        assert_eq!(o.id, k as u64 + 1);
        assert_eq!(o.color, p.rgb);
        assert_eq!(o.xyz, p.xyz);
        assert_eq!(o.error, p.error);
    }
}

/// The fixture model: ENU positions about 100 m up, a mix of oblique views, one looking almost
/// due south (yaw near 180°, where a quaternion sign flip would show), one near-nadir.
fn fixture_model() -> Input {
    let image = |id, camera_id, name: &str, ypr: [f64; 3], t: [f64; 3]| InputImage {
        id,
        camera_id,
        name: name.to_string(),
        c2w: Se3::new(
            c2w_from_yaw_pitch_roll_deg(ypr[0], ypr[1], ypr[2]),
            Vec3::from(t),
        )
        .to_rows(),
    };
    Input {
        cameras: vec![
            InputCamera {
                id: 1,
                width: 518,
                height: 392,
                fx: 412.375,
                fy: 411.9,
                cx: 259.0,
                cy: 196.0,
            },
            InputCamera {
                id: 2,
                width: 4000,
                height: 3000,
                fx: 2934.56789,
                fy: 2934.56789,
                cx: 2001.25,
                cy: 1497.75,
            },
        ],
        images: vec![
            image(
                1,
                1,
                "flight1/DJI_0001.JPG",
                [35.0, -45.0, 1.5],
                [-120.5, 48.25, 95.0],
            ),
            image(
                2,
                1,
                "flight1/DJI_0002.JPG",
                [179.7, -30.0, -2.0],
                [210.125, -75.5, 110.0],
            ),
            image(
                3,
                2,
                "flight2/DJI_0101.JPG",
                [-92.0, -89.6, 0.3],
                [15.0, 300.75, 120.5],
            ),
            image(
                10,
                2,
                "flight2/DJI_0102.JPG",
                [-179.2, -60.0, 4.0],
                [-310.0, -220.4, 98.6],
            ),
        ],
        points: vec![
            InputPoint {
                xyz: [1.25, -3.5, 0.125],
                rgb: [200, 180, 160],
                error: 0.42,
            },
            InputPoint {
                xyz: [-150.75, 88.0, 12.3],
                rgb: [0, 255, 7],
                error: 1.5,
            },
            InputPoint {
                xyz: [305.5, -240.25, -4.75],
                rgb: [12, 34, 56],
                error: 0.0,
            },
        ],
    }
}

/// Rewrites `input.json` and the three `.txt` files; then run the pycolmap script (see
/// `scripts/make_colmap_fixture.py`) to refresh `pycolmap.json`.
#[test]
#[ignore = "regenerates the fixture"]
fn regenerate() {
    let dir = fixture_dir();
    std::fs::create_dir_all(&dir).unwrap();
    let json = serde_json::to_string_pretty(&fixture_model()).unwrap();
    std::fs::write(dir.join("input.json"), json + "\n").unwrap();
    // Write the text files from input.json as read back, the path the check above takes.
    write_colmap_text(&dir, &read_input().to_model()).unwrap();
}
