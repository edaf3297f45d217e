//! `cameras.json`: the cameras of a reconstruction (or of a ground truth) in one file.
//!
//! ```json
//! {"frame": {"type": "enu", "origin": {"lat": 45.03, "lon": 7.62, "h": 349.5}},
//!  "cameras": [{"name": "IMG_0001.jpg", "c2w": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]],
//!               "K": [[fx,0,cx],[0,fy,cy],[0,0,1]], "width": 518, "height": 392,
//!               "core_chunk": 0}]}
//! ```
//! `c2w` is camera-to-world with OpenCV camera axes, rows first; `K` is in pixels of
//! `width × height`; `core_chunk` (optional) is the SLRF chunk whose prediction the camera
//! comes from. `frame` is `{"type": "local"}` for a frame without a geodetic origin.

use crate::error::{IoError, Result};
use crate::scene::Frame;
use geoff3d_core::rotation::is_rotation;
use geoff3d_core::{Pinhole, Se3};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One camera of `cameras.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraRecord {
    pub name: String,
    pub c2w: [[f64; 4]; 4],
    #[serde(rename = "K")]
    pub k: [[f64; 3]; 3],
    pub width: u32,
    pub height: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub core_chunk: Option<usize>,
}

impl CameraRecord {
    pub fn new(name: impl Into<String>, c2w: &Se3, k: &Pinhole, core_chunk: Option<usize>) -> Self {
        CameraRecord {
            name: name.into(),
            c2w: c2w.to_rows(),
            k: [[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]],
            width: k.width,
            height: k.height,
            core_chunk,
        }
    }

    pub fn pose(&self) -> Se3 {
        Se3::from_rows(&self.c2w)
    }

    pub fn pinhole(&self) -> Pinhole {
        Pinhole::new(
            self.k[0][0],
            self.k[1][1],
            self.k[0][2],
            self.k[1][2],
            self.width,
            self.height,
        )
    }

    /// Why this record is unusable, if it is: non-finite numbers, a `c2w` that is not a rigid
    /// transform, or a `K` that is not a pinhole matrix.
    pub fn problem(&self) -> Option<String> {
        let all = self.c2w.iter().flatten().chain(self.k.iter().flatten());
        if !all.into_iter().all(|x| x.is_finite()) {
            return Some("non-finite number".into());
        }
        let bottom = self.c2w[3];
        if bottom != [0.0, 0.0, 0.0, 1.0] {
            return Some(format!(
                "c2w bottom row is {bottom:?}, expected [0, 0, 0, 1]"
            ));
        }
        // 1e-5: JSON writers keep ≥ 7 significant digits; anything worse is not a rotation.
        if !is_rotation(&self.pose().r, 1e-5) {
            return Some("c2w rotation block is not a rotation".into());
        }
        let k = &self.k;
        if k[0][1] != 0.0
            || k[1][0] != 0.0
            || k[2] != [0.0, 0.0, 1.0]
            || !(k[0][0] > 0.0 && k[1][1] > 0.0)
        {
            return Some(format!(
                "K is not [[fx,0,cx],[0,fy,cy],[0,0,1]] with positive focal lengths: {k:?}"
            ));
        }
        None
    }
}

/// The whole file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CamerasJson {
    pub frame: Frame,
    pub cameras: Vec<CameraRecord>,
}

/// Parse `cameras.json` text, checking every camera. `path` is used in error messages only.
pub fn parse_cameras_json(text: &str, path: &Path) -> Result<CamerasJson> {
    let file: CamerasJson = serde_json::from_str(text)
        .map_err(|e| IoError::format(path, format!("cameras.json: {e}")))?;
    for (i, cam) in file.cameras.iter().enumerate() {
        if let Some(problem) = cam.problem() {
            return Err(IoError::format(
                path,
                format!("camera {i} ({:?}): {problem}", cam.name),
            ));
        }
    }
    let mut names: Vec<&str> = file.cameras.iter().map(|c| c.name.as_str()).collect();
    names.sort_unstable();
    if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
        return Err(IoError::format(
            path,
            format!("camera name {:?} appears more than once", w[0]),
        ));
    }
    Ok(file)
}

pub fn read_cameras_json(path: &Path) -> Result<CamerasJson> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
    parse_cameras_json(&text, path)
}

pub fn write_cameras_json(path: &Path, cameras: &CamerasJson) -> Result<()> {
    let text =
        serde_json::to_string_pretty(cameras).map_err(|e| IoError::format(path, e.to_string()))?;
    std::fs::write(path, text + "\n").map_err(|e| IoError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use geoff3d_core::rotation::c2w_from_yaw_pitch_roll_deg;
    use geoff3d_core::{Geodetic, Vec3};

    #[test]
    fn reads_the_documented_example_and_round_trips() {
        let text = r#"{"frame": {"type": "enu", "origin": {"lat": 45.03, "lon": 7.62, "h": 349.5}},
            "cameras": [{"name": "IMG_0001.jpg", "c2w": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]],
            "K": [[400,0,259],[0,400,196],[0,0,1]], "width": 518, "height": 392, "core_chunk": 0}]}"#;
        let file = parse_cameras_json(text, Path::new("cameras.json")).unwrap();
        assert_eq!(
            file.frame,
            Frame::Enu {
                origin: Geodetic::new(45.03, 7.62, 349.5)
            }
        );
        assert_eq!(
            file.cameras[0].pinhole(),
            Pinhole::new(400.0, 400.0, 259.0, 196.0, 518, 392)
        );
        assert_eq!(file.cameras[0].core_chunk, Some(0));

        let c2w = Se3::new(
            c2w_from_yaw_pitch_roll_deg(12.0, -85.0, 0.3),
            Vec3::new(1.0, -2.5, 120.0),
        );
        let local = CamerasJson {
            frame: Frame::Local,
            cameras: vec![CameraRecord::new(
                "a.png",
                &c2w,
                &Pinhole::new(300.0, 301.0, 250.0, 180.0, 518, 378),
                None,
            )],
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cameras.json");
        write_cameras_json(&path, &local).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains(r#""type": "local""#) && !text.contains("core_chunk"));
        let back = read_cameras_json(&path).unwrap();
        assert_eq!(back.frame, local.frame);
        assert_eq!(back.cameras[0].pinhole(), local.cameras[0].pinhole());
        // serde_json parses floats to within one ulp, not always to the nearest.
        let pose = back.cameras[0].pose();
        assert!((pose.r - c2w.r).norm() < 1e-15 && (pose.t - c2w.t).norm() < 1e-13);
    }

    #[test]
    fn refuses_bad_cameras_naming_them() {
        let cam = |c2w: &str, k: &str, name: &str| {
            format!(r#"{{"name": "{name}", "c2w": {c2w}, "K": {k}, "width": 10, "height": 10}}"#)
        };
        let id = "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]";
        let k = "[[5,0,5],[0,5,5],[0,0,1]]";
        let wrap = |cams: Vec<String>| {
            format!(
                r#"{{"frame": {{"type": "local"}}, "cameras": [{}]}}"#,
                cams.join(",")
            )
        };
        let scaled = "[[2,0,0,0],[0,2,0,0],[0,0,2,0],[0,0,0,1]]";
        let cases = [
            wrap(vec![cam(scaled, k, "s.png")]),
            wrap(vec![cam(id, "[[5,0,5],[0,-5,5],[0,0,1]]", "k.png")]),
            wrap(vec![cam(id, k, "d.png"), cam(id, k, "d.png")]),
            wrap(vec![cam("[[1,0,0,0],[0,1,0,0],[0,0,1,0]]", k, "short.png")]),
            r#"{"cameras": []}"#.to_string(),
        ];
        for text in &cases {
            let err = parse_cameras_json(text, Path::new("out/cameras.json"))
                .unwrap_err()
                .to_string();
            assert!(err.contains("out/cameras.json"), "{err}");
        }
    }
}
