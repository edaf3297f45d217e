//! MVSNet-style camera files (`cams/<stem>.txt`): a world-to-camera `extrinsic` 4×4, an
//! `intrinsic` 3×3 in pixels of the camera's resolution, and optionally a line naming
//! `h w [fov|hfov]` followed by the numbers. Commas may separate numbers. Extra numeric lines
//! after the intrinsics (MVSNet's depth range) are ignored.

use crate::error::{IoError, Result};
use geoff3d_core::rotation::{is_rotation, project_to_so3};
use geoff3d_core::{Mat3, Mat4, Pinhole, Se3, Vec3};
use std::fmt::Write as _;
use std::path::Path;

/// A parsed camera file.
#[derive(Clone, Debug, PartialEq)]
pub struct CamFile {
    /// Camera-to-world pose (the inverse of the file's extrinsic).
    pub c2w: Se3,
    /// Intrinsics; `width`/`height` are those of the `h w` line when present, else 0 (the caller
    /// fills in the image size).
    pub k: Pinhole,
    /// (height, width) from the optional size line.
    pub size: Option<(u32, u32)>,
    /// Horizontal field of view (degrees) from the optional size line.
    pub fov_deg: Option<f64>,
}

fn numbers(line: &str) -> Option<Vec<f64>> {
    let toks: Vec<&str> = line
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|t| !t.is_empty())
        .collect();
    if toks.is_empty() {
        return None;
    }
    toks.iter().map(|t| t.parse::<f64>().ok()).collect()
}

/// Parse the text of a camera file. `path` is used in error messages only.
pub fn parse_cam(text: &str, path: &Path) -> Result<CamFile> {
    let lines: Vec<(usize, &str)> = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty())
        .collect();
    let find = |key: &str| {
        lines
            .iter()
            .position(|(_, l)| l.to_ascii_lowercase().starts_with(key))
    };
    let read_rows = |start: usize, rows: usize, cols: usize, what: &str| -> Result<Vec<f64>> {
        let mut out = Vec::with_capacity(rows * cols);
        for r in 0..rows {
            let Some(&(ln, l)) = lines.get(start + 1 + r) else {
                return Err(IoError::format(
                    path,
                    format!("{what}: expected {rows} rows, file ends"),
                ));
            };
            let nums = numbers(l).ok_or_else(|| {
                IoError::line(path, ln, format!("{what}: not a row of numbers: {l:?}"))
            })?;
            if nums.len() != cols {
                return Err(IoError::line(
                    path,
                    ln,
                    format!("{what}: expected {cols} numbers, found {}", nums.len()),
                ));
            }
            if nums.iter().any(|x| !x.is_finite()) {
                return Err(IoError::line(path, ln, format!("{what}: non-finite value")));
            }
            out.extend(nums);
        }
        Ok(out)
    };
    let ext_at =
        find("extrinsic").ok_or_else(|| IoError::format(path, "no `extrinsic` section"))?;
    let int_at =
        find("intrinsic").ok_or_else(|| IoError::format(path, "no `intrinsic` section"))?;
    let e = read_rows(ext_at, 4, 4, "extrinsic")?;
    let k = read_rows(int_at, 3, 3, "intrinsic")?;
    let w2c = Mat4::from_row_slice(&e);
    let bottom = [w2c[(3, 0)], w2c[(3, 1)], w2c[(3, 2)], w2c[(3, 3)]];
    if (bottom[0].abs() + bottom[1].abs() + bottom[2].abs()) > 1e-6
        || (bottom[3] - 1.0).abs() > 1e-6
    {
        return Err(IoError::format(
            path,
            format!("extrinsic: bottom row is {bottom:?}, expected [0, 0, 0, 1]"),
        ));
    }
    let r: Mat3 = w2c.fixed_view::<3, 3>(0, 0).into_owned();
    // Text files carry 6–9 significant digits; accept that rounding and re-orthonormalise,
    // refuse anything that is not a rotation (scaled, sheared or mirrored matrices).
    if !is_rotation(&r, 1e-3) {
        return Err(IoError::format(
            path,
            format!("extrinsic: the 3×3 block is not a rotation (det = {:.6}); expected an orthonormal world-to-camera rotation", r.determinant()),
        ));
    }
    let r = project_to_so3(&r);
    let t: Vec3 = w2c.fixed_view::<3, 1>(0, 3).into_owned();
    let c2w = Se3::new(r, t).inverse();
    if k[1].abs() > 1e-9
        || k[3].abs() > 1e-9
        || k[6].abs() > 1e-9
        || k[7].abs() > 1e-9
        || (k[8] - 1.0).abs() > 1e-9
    {
        return Err(IoError::format(
            path,
            format!("intrinsic: expected [[fx 0 cx] [0 fy cy] [0 0 1]], found {k:?}"),
        ));
    }
    if !(k[0] > 0.0 && k[4] > 0.0) {
        return Err(IoError::format(
            path,
            format!(
                "intrinsic: focal lengths must be positive (fx = {}, fy = {})",
                k[0], k[4]
            ),
        ));
    }
    let mut size = None;
    let mut fov_deg = None;
    if let Some(at) = lines.iter().position(|(_, l)| {
        let toks: Vec<String> = l
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|t| !t.is_empty())
            .map(|t| t.to_ascii_lowercase())
            .collect();
        toks.iter().any(|t| t == "h") && toks.iter().any(|t| t == "w")
    }) {
        let &(ln, l) = lines
            .get(at + 1)
            .ok_or_else(|| IoError::format(path, "size line `h w` has no numbers after it"))?;
        let nums = numbers(l)
            .ok_or_else(|| IoError::line(path, ln, format!("size: not numbers: {l:?}")))?;
        if nums.len() < 2
            || !(nums[0] >= 1.0 && nums[1] >= 1.0)
            || nums[0].fract() != 0.0
            || nums[1].fract() != 0.0
        {
            return Err(IoError::line(
                path,
                ln,
                format!("size: expected `H W [fov]` with positive integers, found {l:?}"),
            ));
        }
        size = Some((nums[0] as u32, nums[1] as u32));
        fov_deg = nums.get(2).copied();
    }
    let (h, w) = size.unwrap_or((0, 0));
    Ok(CamFile {
        c2w,
        k: Pinhole::new(k[0], k[4], k[2], k[5], w, h),
        size,
        fov_deg,
    })
}

/// Read and parse a camera file.
pub fn read_cam(path: &Path) -> Result<CamFile> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
    parse_cam(&text, path)
}

/// Text of a camera file for pose `c2w` and intrinsics `k` (with its size line). Numbers use
/// the shortest representation that reads back to the same f64, so a write/read round trip is
/// exact.
pub fn format_cam(c2w: &Se3, k: &Pinhole) -> String {
    let w2c = c2w.inverse().to_matrix4();
    let mut s = String::from("extrinsic\n");
    for i in 0..4 {
        let _ = writeln!(
            s,
            "{} {} {} {}",
            w2c[(i, 0)],
            w2c[(i, 1)],
            w2c[(i, 2)],
            w2c[(i, 3)]
        );
    }
    s.push_str("\nintrinsic\n");
    let _ = writeln!(s, "{} 0 {}\n0 {} {}\n0 0 1", k.fx, k.cx, k.fy, k.cy);
    let _ = writeln!(s, "\nh w hfov\n{} {} {}", k.height, k.width, k.hfov_deg());
    s
}

/// Write a camera file.
pub fn write_cam(path: &Path, c2w: &Se3, k: &Pinhole) -> Result<()> {
    std::fs::write(path, format_cam(c2w, k)).map_err(|e| IoError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use geoff3d_core::rotation::c2w_from_yaw_pitch_roll_deg;

    #[test]
    fn round_trip_is_exact_up_to_the_inverse() {
        let c2w = Se3::new(
            c2w_from_yaw_pitch_roll_deg(33.0, -80.0, 1.5),
            Vec3::new(12.5, -40.25, 101.0),
        );
        let k = Pinhole::new(400.0, 401.0, 259.0, 196.0, 518, 392);
        let back = parse_cam(&format_cam(&c2w, &k), Path::new("x.txt")).unwrap();
        assert!((back.c2w.r - c2w.r).norm() < 1e-12 && (back.c2w.t - c2w.t).norm() < 1e-9);
        assert_eq!(back.k, k);
        assert_eq!(back.size, Some((392, 518)));
    }

    #[test]
    fn accepts_commas_and_mvsnet_depth_range() {
        let text = "extrinsic\n1,0,0,0\n0,1,0,0\n0,0,1,5\n0,0,0,1\n\nintrinsic\n100 0 50\n0 100 40\n0 0 1\n\n425 2.5\n";
        let cam = parse_cam(text, Path::new("c.txt")).unwrap();
        assert!((cam.c2w.t - Vec3::new(0.0, 0.0, -5.0)).norm() < 1e-12);
        assert_eq!(cam.size, None);
    }

    #[test]
    fn refuses_wrong_matrices_with_the_reason() {
        let scaled =
            "extrinsic\n2 0 0 0\n0 2 0 0\n0 0 2 0\n0 0 0 1\nintrinsic\n100 0 50\n0 100 40\n0 0 1\n";
        let err = parse_cam(scaled, Path::new("cams/a.txt"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("cams/a.txt") && err.contains("not a rotation"),
            "{err}"
        );
        let short = "extrinsic\n1 0 0 0\n0 1 0 0\n0 0 1\nintrinsic\n100 0 50\n0 100 40\n0 0 1\n";
        let err = parse_cam(short, Path::new("b.txt"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("expected 4 numbers"), "{err}");
        let nan = "extrinsic\n1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1\nintrinsic\n100 0 50\n0 100 40\n0 0 1\n";
        assert!(parse_cam(nan, Path::new("n.txt")).is_err());
        let mirrored = "extrinsic\n1 0 0 0\n0 1 0 0\n0 0 -1 0\n0 0 0 1\nintrinsic\n100 0 50\n0 100 40\n0 0 1\n";
        assert!(parse_cam(mirrored, Path::new("m.txt")).is_err());
        assert!(parse_cam("intrinsic\n1 0 0\n0 1 0\n0 0 1\n", Path::new("e.txt")).is_err());
    }
}
