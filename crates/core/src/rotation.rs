//! Rotation helpers: elementary rotations, the DJI/aircraft attitude convention, projection of
//! a noisy matrix onto SO(3), and geodesic angles.

use crate::{Mat3, Vec3};

/// Rotation about the world z axis (counter-clockwise seen from above, radians).
pub fn rot_z(theta: f64) -> Mat3 {
    let (s, c) = theta.sin_cos();
    Mat3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// Rotation about the x axis (radians).
pub fn rot_x(theta: f64) -> Mat3 {
    let (s, c) = theta.sin_cos();
    Mat3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

/// Rotation about the y axis (radians).
pub fn rot_y(theta: f64) -> Mat3 {
    let (s, c) = theta.sin_cos();
    Mat3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// Camera-to-world rotation (OpenCV camera axes, ENU world) of a camera whose attitude is given
/// in the convention of drone gimbals and airframes: `yaw` clockwise from north, `pitch` with
/// 0 = looking at the horizon and −90 = looking straight down (nadir), `roll` positive = right
/// side down. All in degrees.
///
/// At yaw = pitch = roll = 0 the camera looks north along the horizon with image x pointing
/// east and image y pointing down. The body rotations are applied intrinsically in the order
/// yaw (about the down axis), pitch (about the right axis), roll (about the forward axis).
pub fn c2w_from_yaw_pitch_roll_deg(yaw: f64, pitch: f64, roll: f64) -> Mat3 {
    // Columns: camera x (right) = east, camera y (down) = −up, camera z (forward) = north.
    let base = Mat3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0);
    // Yaw clockwise from north = rotation about −z_world by yaw, i.e. rot_z(−yaw).
    let yaw_r = rot_z(-yaw.to_radians());
    // Pitch up about the camera's right axis (camera x): positive pitch tilts forward to the sky.
    // In camera axes (y down, z forward) raising the nose is rotation about x by −pitch.
    let pitch_r = rot_x(pitch.to_radians());
    // Roll about the forward axis (camera z); right side down is a positive rotation about z.
    let roll_r = rot_z(roll.to_radians());
    yaw_r * base * pitch_r * roll_r
}

/// Inverse of [`c2w_from_yaw_pitch_roll_deg`] away from pitch = ±90° (where yaw and roll
/// both turn about the vertical and only their difference is defined): (yaw, pitch, roll)
/// in degrees, yaw in (−180, 180].
pub fn yaw_pitch_roll_deg_from_c2w(r: &Mat3) -> (f64, f64, f64) {
    // r = Rz(−yaw)·B·Rx(pitch)·Rz(roll). Forward axis in world = third column of r.
    let fwd = r.column(2);
    let pitch = fwd.z.clamp(-1.0, 1.0).asin();
    // Horizontal heading of the camera's "up-at-roll-0" frame: use Rz(−yaw)·B·Rx(pitch) e_x
    // = Rz(−yaw)·(1,0,0); recover it from the right axis after removing roll.
    let right = r.column(0);
    let down = r.column(1);
    // With r = A·Rz(roll), A = Rz(−yaw)·B·Rx(pitch):
    // A e_x is horizontal, A e_y = down-ish with z = −cos(pitch).
    // r e_x = cos(roll) A e_x + sin(roll) A e_y ⇒ right.z = −sin(roll) cos(pitch).
    // r e_y = −sin(roll) A e_x + cos(roll) A e_y ⇒ down.z = −cos(roll) cos(pitch).
    let roll = (-right.z).atan2(-down.z);
    // A e_x = cos(roll) right − sin(roll) down = Rz(−yaw)·(1,0,0) = (cos yaw, −sin yaw, 0).
    let (sr, cr) = roll.sin_cos();
    let ax: Vec3 = right * cr - down * sr;
    let yaw = (-ax.y).atan2(ax.x);
    (yaw.to_degrees(), pitch.to_degrees(), roll.to_degrees())
}

/// Camera-to-world rotation of a camera fixed nadir to an airframe whose attitude is `heading`
/// (clockwise from north), `pitch` (nose up positive) and `roll` (right wing down positive), in
/// degrees (aerospace Z-Y-X order). The image top points to the aircraft's nose, so at zero
/// pitch and roll this equals the gimbal rotation with pitch −90 and the same yaw.
pub fn c2w_from_airframe_nadir_camera_deg(heading: f64, pitch: f64, roll: f64) -> Mat3 {
    // Body axes (forward, right, down) in ENU at heading 0: north, east, down.
    let body_to_enu = Mat3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0);
    let attitude =
        rot_z(heading.to_radians()) * rot_y(pitch.to_radians()) * rot_x(roll.to_radians());
    // Camera axes in body coordinates: x = right, y = backward (image down), z = down.
    let camera_in_body = Mat3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    body_to_enu * attitude * camera_in_body
}

/// Closest rotation to `m` in the Frobenius sense (SVD projection with reflection fix).
pub fn project_to_so3(m: &Mat3) -> Mat3 {
    let svd = m.svd(true, true);
    let u = svd.u.expect("u requested");
    let v_t = svd.v_t.expect("v_t requested");
    let mut d = Mat3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    u * d * v_t
}

/// Geodesic angle between two rotations, radians in [0, π].
pub fn rotation_angle_between(a: &Mat3, b: &Mat3) -> f64 {
    let rel = a.transpose() * b;
    let c = ((rel.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    c.acos()
}

/// True when `m` is a rotation: orthonormal within `tol` and with determinant +1.
pub fn is_rotation(m: &Mat3, tol: f64) -> bool {
    if !m.iter().all(|x| x.is_finite()) {
        return false;
    }
    let err = (m.transpose() * m - Mat3::identity()).abs().max();
    err <= tol && (m.determinant() - 1.0).abs() <= tol * 3.0
}

/// Rotation from an axis-angle vector (radians, Rodrigues).
pub fn exp_so3(w: &Vec3) -> Mat3 {
    nalgebra::Rotation3::new(*w).into_inner()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nadir_camera_looks_down_with_image_top_forward() {
        // Gimbal pitch −90, yaw 0 (flying north): optical axis down, image x east, image
        // y (down in the image) towards south: the top of the image points north.
        let r = c2w_from_yaw_pitch_roll_deg(0.0, -90.0, 0.0);
        let fwd = r.column(2);
        assert!((fwd - Vec3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        assert!((r.column(0) - Vec3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((r.column(1) - Vec3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn yaw_is_clockwise_from_north() {
        // Yaw 90 = heading east: a horizon camera then looks east.
        let r = c2w_from_yaw_pitch_roll_deg(90.0, 0.0, 0.0);
        assert!((r.column(2) - Vec3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
        // Nadir with yaw 90: the image top (−y) points east.
        let r = c2w_from_yaw_pitch_roll_deg(90.0, -90.0, 0.0);
        assert!((-r.column(1) - Vec3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn positive_roll_lowers_the_right_side() {
        let r = c2w_from_yaw_pitch_roll_deg(0.0, 0.0, 10.0);
        assert!(r.column(0).z < 0.0);
    }

    #[test]
    fn airframe_nadir_camera_matches_gimbal_nadir_when_level() {
        for h in [0.0, 37.0, -120.0] {
            let a = c2w_from_airframe_nadir_camera_deg(h, 0.0, 0.0);
            let b = c2w_from_yaw_pitch_roll_deg(h, -90.0, 0.0);
            assert!((a - b).norm() < 1e-12);
        }
        // Nose up turns the belly, and the nadir camera's optical axis, forwards.
        let up = c2w_from_airframe_nadir_camera_deg(0.0, 10.0, 0.0);
        assert!(up.column(2).y > 0.0);
        // Right wing down tilts the optical axis to the left (west when flying north).
        let rolled = c2w_from_airframe_nadir_camera_deg(0.0, 0.0, 10.0);
        assert!(rolled.column(2).x < 0.0);
    }

    #[test]
    fn attitude_round_trip() {
        for &(y, p, r) in &[
            (10.0, -60.0, 3.0),
            (-170.0, -89.0, 0.5),
            (45.0, 20.0, -30.0),
        ] {
            let m = c2w_from_yaw_pitch_roll_deg(y, p, r);
            assert!(is_rotation(&m, 1e-12));
            let (y2, p2, r2) = yaw_pitch_roll_deg_from_c2w(&m);
            assert!((y - y2).abs() < 1e-9 && (p - p2).abs() < 1e-9 && (r - r2).abs() < 1e-9);
        }
    }
}
