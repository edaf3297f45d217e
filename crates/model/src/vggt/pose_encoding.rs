//! VGGT's pose encoding to cameras: translation t, quaternion q (x, y, z, w: scalar last) and
//! the vertical and horizontal fields of view give the extrinsic [R | t] (camera from world,
//! OpenCV axes) and pinhole intrinsics with the principal point at the image centre.

/// One view's camera from its 9-value encoding, for an image of `height` × `width` pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DecodedCamera {
    /// Row-major 3×4 [R | t]: x_cam = R·x_world + t.
    pub extrinsic: [f32; 12],
    /// Row-major 3×3 K in pixels.
    pub intrinsic: [f32; 9],
}

/// The rotation of a quaternion (x, y, z, w), normalised by its squared norm as the reference
/// does (it need not be a unit quaternion), row-major.
pub fn quaternion_to_matrix([i, j, k, r]: [f32; 4]) -> [f32; 9] {
    let two_s = 2.0 / (i * i + j * j + k * k + r * r);
    [
        1.0 - two_s * (j * j + k * k),
        two_s * (i * j - k * r),
        two_s * (i * k + j * r),
        two_s * (i * j + k * r),
        1.0 - two_s * (i * i + k * k),
        two_s * (j * k - i * r),
        two_s * (i * k - j * r),
        two_s * (j * k + i * r),
        1.0 - two_s * (i * i + j * j),
    ]
}

/// Decode one encoding `[t (3), q (4), fov_h, fov_w]`.
pub fn decode(encoding: &[f32], height: usize, width: usize) -> DecodedCamera {
    let r = quaternion_to_matrix([encoding[3], encoding[4], encoding[5], encoding[6]]);
    let mut extrinsic = [0f32; 12];
    for row in 0..3 {
        extrinsic[4 * row..4 * row + 3].copy_from_slice(&r[3 * row..3 * row + 3]);
        extrinsic[4 * row + 3] = encoding[row];
    }
    let (h, w) = (height as f32, width as f32);
    let fy = (h / 2.0) / (encoding[7] / 2.0).tan();
    let fx = (w / 2.0) / (encoding[8] / 2.0).tan();
    DecodedCamera {
        extrinsic,
        intrinsic: [fx, 0.0, w / 2.0, 0.0, fy, h / 2.0, 0.0, 0.0, 1.0],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_quarter_turn_about_z_and_fields_of_view_give_the_expected_camera() {
        let half = std::f32::consts::FRAC_PI_4;
        // Not a unit quaternion: the reference divides by the squared norm.
        let q = [0.0, 0.0, 2.0 * half.sin(), 2.0 * half.cos()];
        let fov = 2.0 * (0.5f32).atan(); // tan(fov/2) = 0.5
        let cam = decode(&[1.0, 2.0, 3.0, q[0], q[1], q[2], q[3], fov, fov], 100, 200);
        let want_r = [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        for row in 0..3 {
            for col in 0..3 {
                let got = cam.extrinsic[4 * row + col];
                assert!(
                    (got - want_r[3 * row + col]).abs() < 1e-6,
                    "{row},{col}: {got}"
                );
            }
            assert_eq!(cam.extrinsic[4 * row + 3], [1.0, 2.0, 3.0][row]);
        }
        let k = cam.intrinsic;
        assert!(
            (k[0] - 200.0).abs() < 1e-3 && (k[4] - 100.0).abs() < 1e-3,
            "{k:?}"
        );
        assert_eq!((k[2], k[5], k[8]), (100.0, 50.0, 1.0));
    }
}
