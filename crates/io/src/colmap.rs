//! COLMAP sparse models in the text format (`cameras.txt`, `images.txt`, `points3D.txt`), so a
//! geoff3d reconstruction opens in COLMAP and in the tools that read its models (Gaussian
//! splatting and NeRF trainers, pycolmap).
//!
//! Conventions, and why nothing but the pose needs converting:
//! - COLMAP cameras use the OpenCV axes (x right, y down, z forward), as geoff3d does.
//! - COLMAP stores the world-to-camera pose (`cam_from_world`) as a Hamilton quaternion
//!   `QW QX QY QZ` and a translation; geoff3d poses are camera-to-world, so the writer inverts.
//! - COLMAP puts the centre of the top-left pixel at (0.5, 0.5), as geoff3d does, so `cx`/`cy`
//!   are written unchanged (no half-pixel shift).
//!
//! Only undistorted `PINHOLE` cameras are written, and no 2-D observations: images have an
//! empty points line and points an empty track. Numbers use Rust's shortest round-trip
//! formatting, so every f64 reads back bit for bit.

use crate::error::{IoError, Result};
use geoff3d_core::rotation::is_rotation;
use geoff3d_core::{Mat3, Se3, Vec3};
use nalgebra::{Rotation3, UnitQuaternion};
use std::collections::HashSet;
use std::fmt::Write as _;
use std::path::Path;

/// A `PINHOLE` camera: focal lengths and principal point in pixels of `width × height`, pixel
/// centres at +0.5 (the COLMAP and geoff3d convention alike).
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapCamera {
    pub id: u32,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// A registered image: its camera, file name (relative to the image folder) and
/// camera-to-world pose (OpenCV camera axes).
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapImage {
    pub id: u32,
    pub camera_id: u32,
    pub name: String,
    pub c2w: Se3,
}

/// A 3-D point with its colour and mean reprojection error (pixels). Point ids are assigned
/// in order, starting at 1.
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapPoint {
    pub xyz: [f64; 3],
    pub rgb: [u8; 3],
    pub error: f64,
}

/// A whole sparse model.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ColmapModel {
    pub cameras: Vec<ColmapCamera>,
    pub images: Vec<ColmapImage>,
    pub points: Vec<ColmapPoint>,
}

/// Tolerance of the rotation check: poses come from f64 optimisation or from JSON with at
/// least 7 significant digits; anything further off is not a rotation.
const ROTATION_TOL: f64 = 1e-6;

impl ColmapModel {
    /// Why COLMAP could not read this model back as written, if it could not: non-finite or
    /// non-positive numbers, a pose that is not a rotation, duplicate ids or names, an image
    /// whose camera is missing, or a name COLMAP would cut short.
    pub fn problem(&self) -> Option<String> {
        let mut camera_ids = HashSet::new();
        for c in &self.cameras {
            if c.id == u32::MAX {
                // COLMAP's "invalid camera" sentinel.
                return Some(format!("camera id {} is reserved", c.id));
            }
            if !camera_ids.insert(c.id) {
                return Some(format!("duplicate camera id {}", c.id));
            }
            if c.width == 0 || c.height == 0 {
                return Some(format!("camera {}: zero width or height", c.id));
            }
            if !(c.fx > 0.0 && c.fy > 0.0 && c.fx.is_finite() && c.fy.is_finite()) {
                return Some(format!("camera {}: focal lengths must be positive", c.id));
            }
            if !(c.cx.is_finite() && c.cy.is_finite()) {
                return Some(format!("camera {}: non-finite principal point", c.id));
            }
        }
        let mut image_ids = HashSet::new();
        let mut names = HashSet::new();
        for im in &self.images {
            if im.id == u32::MAX {
                return Some(format!("image id {} is reserved", im.id));
            }
            if !image_ids.insert(im.id) {
                return Some(format!("duplicate image id {}", im.id));
            }
            if !camera_ids.contains(&im.camera_id) {
                return Some(format!(
                    "image {} refers to missing camera {}",
                    im.id, im.camera_id
                ));
            }
            if let Some(why) = name_problem(&im.name) {
                return Some(format!("image {} name {:?}: {why}", im.id, im.name));
            }
            if !names.insert(im.name.as_str()) {
                return Some(format!("duplicate image name {:?}", im.name));
            }
            if !im.c2w.is_finite() {
                return Some(format!("image {}: non-finite pose", im.id));
            }
            if !is_rotation(&im.c2w.r, ROTATION_TOL) {
                return Some(format!("image {}: c2w rotation is not a rotation", im.id));
            }
        }
        for (i, p) in self.points.iter().enumerate() {
            if !(p.xyz.iter().all(|x| x.is_finite()) && p.error.is_finite()) {
                return Some(format!("point {}: non-finite value", i + 1));
            }
        }
        None
    }
}

/// COLMAP reads NAME as the text up to the first space, after trimming the line, so a name with
/// any whitespace (or a line break, which would split the record) would not read back.
fn name_problem(name: &str) -> Option<&'static str> {
    if name.is_empty() {
        Some("empty")
    } else if name.contains(['\n', '\r']) {
        Some("contains a line break")
    } else if name.chars().any(char::is_whitespace) {
        Some("contains whitespace, which COLMAP's reader stops at")
    } else if name.chars().any(char::is_control) {
        Some("contains a control character")
    } else {
        None
    }
}

/// World-to-camera pose of a camera-to-world one, as COLMAP stores it: the unit quaternion
/// `[qw, qx, qy, qz]` (Hamilton, w first, sign fixed so qw ≥ 0) and the translation.
///
/// The translation is computed with the rotation of the written quaternion (`t = −R(q)·C`), so
/// the projection centre COLMAP derives from the file, `−R(q)ᵀ·t`, is `C` to rounding, even
/// when the input rotation is only orthonormal to the 1e-6 tolerance of the model check.
pub fn cam_from_world(c2w: &Se3) -> ([f64; 4], [f64; 3]) {
    let w2c: Mat3 = c2w.r.transpose();
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(w2c));
    let (mut w, mut x, mut y, mut z) = (q.w, q.i, q.j, q.k);
    let norm = (w * w + x * x + y * y + z * z).sqrt();
    (w, x, y, z) = (w / norm, x / norm, y / norm, z / norm);
    // q and −q are the same rotation; COLMAP and most tools print qw ≥ 0. At qw = 0 (a
    // half-turn) the first non-zero vector component is made positive instead.
    let flip = if w != 0.0 {
        w < 0.0
    } else {
        [x, y, z].into_iter().find(|v| *v != 0.0).unwrap_or(0.0) < 0.0
    };
    if flip {
        (w, x, y, z) = (-w, -x, -y, -z);
    }
    let r = UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(w, x, y, z))
        .to_rotation_matrix()
        .into_inner();
    let t: Vec3 = -(r * c2w.t);
    ([w, x, y, z], [t.x, t.y, t.z])
}

/// Shortest text that parses back to the same f64: plain decimals for everyday magnitudes,
/// exponent form for tiny or huge ones (Rust's `{}` never uses an exponent, which would spell
/// 1e-300 with 300 zeros). Negative zero is written as 0.
fn num(v: f64) -> String {
    let v = v + 0.0; // −0 + 0 = +0
    let a = v.abs();
    if a != 0.0 && !(1e-5..1e16).contains(&a) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// The contents of `cameras.txt`, `images.txt` and `points3D.txt`, in that order, with the
/// header comments COLMAP itself writes. Does not validate: see [`ColmapModel::problem`]
/// (which [`write_colmap_text`] checks).
pub fn encode_colmap_text(model: &ColmapModel) -> (String, String, String) {
    let mut cameras = String::new();
    cameras.push_str("# Camera list with one line of data per camera:\n");
    cameras.push_str("#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n");
    let _ = writeln!(cameras, "# Number of cameras: {}", model.cameras.len());
    for c in &model.cameras {
        let _ = writeln!(
            cameras,
            "{} PINHOLE {} {} {} {} {} {}",
            c.id,
            c.width,
            c.height,
            num(c.fx),
            num(c.fy),
            num(c.cx),
            num(c.cy)
        );
    }

    let mut images = String::new();
    images.push_str("# Image list with two lines of data per image:\n");
    images.push_str("#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n");
    images.push_str("#   POINTS2D[] as (X, Y, POINT3D_ID)\n");
    let _ = writeln!(
        images,
        "# Number of images: {}, mean observations per image: 0",
        model.images.len()
    );
    for im in &model.images {
        let (q, t) = cam_from_world(&im.c2w);
        let _ = writeln!(
            images,
            "{} {} {} {} {} {} {} {} {} {}",
            im.id,
            num(q[0]),
            num(q[1]),
            num(q[2]),
            num(q[3]),
            num(t[0]),
            num(t[1]),
            num(t[2]),
            im.camera_id,
            im.name
        );
        // No 2-D observations: the points line is empty.
        images.push('\n');
    }

    let mut points = String::new();
    points.push_str("# 3D point list with one line of data per point:\n");
    points
        .push_str("#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n");
    let _ = writeln!(
        points,
        "# Number of points: {}, mean track length: 0",
        model.points.len()
    );
    for (i, p) in model.points.iter().enumerate() {
        let _ = writeln!(
            points,
            "{} {} {} {} {} {} {} {}",
            i + 1,
            num(p.xyz[0]),
            num(p.xyz[1]),
            num(p.xyz[2]),
            p.rgb[0],
            p.rgb[1],
            p.rgb[2],
            num(p.error)
        );
    }
    (cameras, images, points)
}

/// Validate the model and write `dir/cameras.txt`, `dir/images.txt` and `dir/points3D.txt`,
/// creating `dir` if needed.
pub fn write_colmap_text(dir: &Path, model: &ColmapModel) -> Result<()> {
    if let Some(why) = model.problem() {
        return Err(IoError::format(dir, format!("COLMAP model: {why}")));
    }
    std::fs::create_dir_all(dir).map_err(|e| IoError::io(dir, e))?;
    let (cameras, images, points) = encode_colmap_text(model);
    for (name, text) in [
        ("cameras.txt", cameras),
        ("images.txt", images),
        ("points3D.txt", points),
    ] {
        let path = dir.join(name);
        std::fs::write(&path, text).map_err(|e| IoError::io(&path, e))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use geoff3d_core::rotation::{c2w_from_yaw_pitch_roll_deg, rot_z};
    use proptest::prelude::*;

    fn model() -> ColmapModel {
        ColmapModel {
            cameras: vec![ColmapCamera {
                id: 1,
                width: 518,
                height: 392,
                fx: 400.5,
                fy: 401.25,
                cx: 259.0,
                cy: 196.0,
            }],
            images: vec![
                ColmapImage {
                    id: 1,
                    camera_id: 1,
                    name: "IMG_0001.JPG".into(),
                    c2w: Se3::new(
                        c2w_from_yaw_pitch_roll_deg(30.0, -60.0, 2.0),
                        Vec3::new(10.0, -20.0, 80.0),
                    ),
                },
                ColmapImage {
                    id: 7,
                    camera_id: 1,
                    name: "sub/IMG_0002.JPG".into(),
                    c2w: Se3::new(
                        c2w_from_yaw_pitch_roll_deg(179.9, -89.5, 0.0),
                        Vec3::new(0.0, 0.0, 100.0),
                    ),
                },
            ],
            points: vec![ColmapPoint {
                xyz: [1.5, -2.25, 3.0],
                rgb: [255, 0, 7],
                error: 0.5,
            }],
        }
    }

    fn quat_to_matrix(q: [f64; 4]) -> Mat3 {
        UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]))
            .to_rotation_matrix()
            .into_inner()
    }

    fn parse(line: &str) -> Vec<f64> {
        line.split(' ').map(|t| t.parse().unwrap()).collect()
    }

    #[test]
    fn headers_and_counts_follow_colmap() {
        let (cameras, images, points) = encode_colmap_text(&model());
        let cam_lines: Vec<&str> = cameras.lines().collect();
        assert_eq!(cam_lines[2], "# Number of cameras: 1");
        assert_eq!(cam_lines[3], "1 PINHOLE 518 392 400.5 401.25 259 196");
        assert_eq!(cam_lines.len(), 4);
        let im_lines: Vec<&str> = images.lines().collect();
        assert_eq!(
            im_lines[3],
            "# Number of images: 2, mean observations per image: 0"
        );
        // Two lines per image, the second (observations) empty.
        assert_eq!(im_lines.len(), 4 + 2 * 2);
        assert!(im_lines[4].starts_with("1 ") && im_lines[4].ends_with(" 1 IMG_0001.JPG"));
        assert_eq!(im_lines[5], "");
        assert!(im_lines[6].starts_with("7 ") && im_lines[6].ends_with(" 1 sub/IMG_0002.JPG"));
        assert_eq!(im_lines[7], "");
        let pt_lines: Vec<&str> = points.lines().collect();
        assert_eq!(pt_lines[2], "# Number of points: 1, mean track length: 0");
        assert_eq!(pt_lines[3], "1 1.5 -2.25 3 255 0 7 0.5");
        for text in [&cameras, &images, &points] {
            assert!(text.ends_with('\n'));
        }
    }

    #[test]
    fn image_line_holds_the_inverse_pose() {
        let m = model();
        let (_, images, _) = encode_colmap_text(&m);
        let line = images.lines().nth(4).unwrap();
        let v = parse(line.rsplitn(3, ' ').nth(2).unwrap());
        let q = [v[1], v[2], v[3], v[4]];
        let t = Vec3::new(v[5], v[6], v[7]);
        let c2w = m.images[0].c2w;
        let r = quat_to_matrix(q);
        assert!((r - c2w.r.transpose()).abs().max() < 1e-15);
        // Projection centre −Rᵀ t recovers the camera position.
        assert!((-(r.transpose() * t) - c2w.t).abs().max() < 1e-12);
        assert!(q[0] >= 0.0);
    }

    #[test]
    fn numbers_round_trip_exactly() {
        for v in [
            0.1,
            1.0 / 3.0,
            -2.5e-300,
            1e-5,
            9.999e-6,
            1e16,
            123_456_789.123_456_79,
            f64::MIN_POSITIVE,
        ] {
            assert_eq!(num(v).parse::<f64>().unwrap(), v, "{}", num(v));
        }
        assert_eq!(num(-0.0), "0");
        assert_eq!(num(1e-20), "1e-20");
        assert_eq!(num(259.0), "259");
    }

    #[test]
    fn half_turns_get_a_canonical_sign() {
        // Exact half-turns have qw = 0, where the vector part decides the sign.
        let about_z = Mat3::new(-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0);
        let (q, _) = cam_from_world(&Se3::new(about_z, Vec3::zeros()));
        assert_eq!(q, [0.0, 0.0, 0.0, 1.0]);
        // Straight nadir with image top to the north: a half-turn about east.
        let nadir = c2w_from_yaw_pitch_roll_deg(0.0, -90.0, 0.0);
        let (q, _) = cam_from_world(&Se3::new(nadir, Vec3::zeros()));
        assert!(q[0].abs() < 1e-15 && q[1] > 0.0, "{q:?}");
        // Either side of the half-turn, qw ≥ 0 keeps the sign from jumping with rounding.
        for eps in [1e-9, -1e-9] {
            let (q, _) =
                cam_from_world(&Se3::new(rot_z(std::f64::consts::PI + eps), Vec3::zeros()));
            assert!(q[0] >= 0.0 && (q[3].abs() - 1.0).abs() < 1e-15, "{q:?}");
        }
    }

    proptest! {
        #[test]
        fn quaternion_round_trip(yaw in -180.0f64..180.0, pitch in -90.0f64..30.0,
                                 roll in -30.0f64..30.0,
                                 c in prop::array::uniform3(-1e3f64..1e3)) {
            let c2w = Se3::new(c2w_from_yaw_pitch_roll_deg(yaw, pitch, roll), Vec3::from(c));
            let (q, t) = cam_from_world(&c2w);
            let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            prop_assert!((norm - 1.0).abs() < 1e-15);
            prop_assert!(q[0] >= 0.0);
            let r = quat_to_matrix(q);
            prop_assert!((r - c2w.r.transpose()).abs().max() < 1e-14);
            let centre = -(r.transpose() * Vec3::from(t));
            prop_assert!((centre - c2w.t).abs().max() < 1e-10);
        }
    }

    #[test]
    fn writes_three_files_and_refuses_bad_models() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("sparse/0");
        write_colmap_text(&out, &model()).unwrap();
        let (cameras, images, points) = encode_colmap_text(&model());
        assert_eq!(
            std::fs::read_to_string(out.join("cameras.txt")).unwrap(),
            cameras
        );
        assert_eq!(
            std::fs::read_to_string(out.join("images.txt")).unwrap(),
            images
        );
        assert_eq!(
            std::fs::read_to_string(out.join("points3D.txt")).unwrap(),
            points
        );

        let refused = |edit: &dyn Fn(&mut ColmapModel), want: &str| {
            let mut m = model();
            edit(&mut m);
            let err = write_colmap_text(&dir.path().join("bad"), &m)
                .unwrap_err()
                .to_string();
            assert!(err.contains(want), "{err:?} lacks {want:?}");
            assert!(err.contains("bad"), "{err:?} names the directory");
        };
        refused(&|m| m.images[1].camera_id = 9, "missing camera 9");
        refused(&|m| m.images[1].id = 1, "duplicate image id 1");
        refused(
            &|m| m.cameras.push(m.cameras[0].clone()),
            "duplicate camera id",
        );
        refused(&|m| m.images[0].name = "a\nb".into(), "line break");
        refused(&|m| m.images[0].name = "a b.jpg".into(), "whitespace");
        refused(&|m| m.images[0].name = String::new(), "empty");
        refused(
            &|m| m.images[1].name = m.images[0].name.clone(),
            "duplicate image name",
        );
        refused(&|m| m.images[0].c2w.r[(0, 0)] = 2.0, "not a rotation");
        refused(&|m| m.images[0].c2w.r = -Mat3::identity(), "not a rotation");
        refused(&|m| m.images[0].c2w.t.x = f64::NAN, "non-finite pose");
        refused(&|m| m.cameras[0].fx = 0.0, "focal");
        refused(&|m| m.cameras[0].cy = f64::INFINITY, "principal point");
        refused(&|m| m.cameras[0].width = 0, "zero width");
        refused(&|m| m.points[0].xyz[2] = f64::NAN, "point 1");
        refused(&|m| m.points[0].error = f64::INFINITY, "point 1");
        assert!(
            !dir.path().join("bad").exists(),
            "nothing written on refusal"
        );
    }
}
