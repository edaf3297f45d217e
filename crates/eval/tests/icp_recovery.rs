//! The evaluation ICP recovers a known similarity between terrain-like clouds: started from the
//! camera Sim(3) of noisy cameras, the 8 protocol iterations reach the true similarity.

use geoff3d_core::rng::{normal, rng_for, Stage};
use geoff3d_core::rotation::{
    c2w_from_yaw_pitch_roll_deg, rot_x, rot_y, rot_z, rotation_angle_between,
};
use geoff3d_core::{Se3, Sim3, Vec3};
use geoff3d_eval::align::{icp_sim3, IcpParams};
use geoff3d_eval::pose_metrics::{camera_sim3, CameraPair};
use rand::Rng as _;

/// Rolling terrain with buildings over 200 m × 200 m, sampled at random positions.
fn terrain(n: usize) -> Vec<[f64; 3]> {
    let mut rng = rng_for(42, Stage::Other(7), 0);
    (0..n)
        .map(|_| {
            let (x, y): (f64, f64) = (rng.gen_range(-100.0..100.0), rng.gen_range(-100.0..100.0));
            let mut z = 6.0 * (x / 23.0).sin() * (y / 17.0).cos()
                + 0.03 * x
                + 2.0 * (x / 5.0).sin() * (y / 7.0).sin();
            for (cx, cy, h) in [
                (-40.0, 20.0, 10.0),
                (30.0, -25.0, 15.0),
                (10.0, 50.0, 8.0),
                (-60.0, -60.0, 12.0),
            ] {
                if (x - cx).abs() < 8.0 && (y - cy).abs() < 6.0 {
                    z += h;
                }
            }
            [x, y, z]
        })
        .collect()
}

#[test]
fn recovers_yaw_5deg_translation_3m_scale_1_02() {
    let truth = Sim3::new(
        1.02,
        rot_z(5f64.to_radians()) * rot_x(0.4f64.to_radians()) * rot_y(-0.3f64.to_radians()),
        Vec3::new(2.0, -2.0, 1.0),
    );
    assert!((truth.t.norm() - 3.0).abs() < 1e-12);
    let inv = truth.inverse();
    // The prediction: the GT surface in a frame off by truth⁻¹.
    let gt = terrain(60_000);
    let pred: Vec<[f64; 3]> = gt
        .iter()
        .map(|p| inv.apply(&Vec3::from(*p)).into())
        .collect();
    // Its cameras: a 6 × 5 grid at 80 m, predicted with 0.3 m of noise.
    let mut rng = rng_for(42, Stage::Other(8), 0);
    let pairs: Vec<CameraPair> = (0..30)
        .map(|i| {
            let gt_cam = Se3::new(
                c2w_from_yaw_pitch_roll_deg(0.0, -90.0, 0.0),
                Vec3::new(
                    -75.0 + 30.0 * (i % 6) as f64,
                    -60.0 + 30.0 * (i / 6) as f64,
                    80.0,
                ),
            );
            let mut pred_cam = inv.apply_pose(&gt_cam);
            pred_cam.t += Vec3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng)) * 0.3;
            CameraPair {
                name: format!("{i}"),
                pred: pred_cam,
                gt: gt_cam,
            }
        })
        .collect();
    let start = camera_sim3(&pairs).unwrap();
    let start_err = rotation_angle_between(&start.r, &truth.r).to_degrees();
    assert!(
        start_err > 0.02,
        "the cameras alone already give {start_err}°: the test would not exercise the ICP"
    );

    let r = icp_sim3(&pred, &gt, &IcpParams::default(), start, 0).unwrap();
    assert_eq!(r.iterations_run, 8);
    let est = r.transform;
    let rot_err = rotation_angle_between(&est.r, &truth.r).to_degrees();
    assert!(
        rot_err < 0.01,
        "rotation error {rot_err}° (from {start_err}°)"
    );
    assert!(
        (est.t - truth.t).norm() < 0.01,
        "translation error {} m",
        (est.t - truth.t).norm()
    );
    assert!((est.s - truth.s).abs() < 1e-4, "scale {}", est.s);
}
