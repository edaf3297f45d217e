//! The evaluation ICP recovers a known similarity between terrain-like clouds.
//!
//! * The default schedule (`converge`, point-to-plane with scale) started from the identity —
//!   no cameras — recovers a 5° yaw (with and without tilt), a scale of 1.02 and a 3 m shift
//!   between two independent, noisy samples of the same terrain, and stops by its criterion.
//! * The paper's schedule (8 point-to-point iterations) runs exactly 8 iterations: from the
//!   identity it stops about 4.5° short; from the camera Sim(3) of noisy cameras it reaches the
//!   true similarity.

use geoff3d_core::rng::{normal, rng_for, Stage};
use geoff3d_core::rotation::{
    c2w_from_yaw_pitch_roll_deg, rot_x, rot_y, rot_z, rotation_angle_between,
};
use geoff3d_core::{Mat3, Se3, Sim3, Vec3};
use geoff3d_eval::align::{icp_sim3, IcpIterations, IcpParams, IcpResult, IcpStop};
use geoff3d_eval::pose_metrics::{camera_sim3, CameraPair};
use rand::Rng as _;

/// Rolling terrain with buildings over 200 m × 200 m, sampled at random positions (stream
/// `seed`).
fn terrain(n: usize, seed: u64) -> Vec<[f64; 3]> {
    let mut rng = rng_for(seed, Stage::Other(7), 0);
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

/// `points` mapped through `t`, with isotropic Gaussian noise of `sigma` metres added first.
fn observe(points: &[[f64; 3]], sigma: f64, t: &Sim3, seed: u64) -> Vec<[f64; 3]> {
    let mut rng = rng_for(seed, Stage::Other(9), 0);
    points
        .iter()
        .map(|p| {
            let noise = Vec3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng)) * sigma;
            t.apply(&(Vec3::from(*p) + noise)).into()
        })
        .collect()
}

/// Yaw 5° (and optionally a 1.5° / −1° tilt), scale 1.02, a 3 m shift.
fn truth(tilt: bool) -> Sim3 {
    let yaw = rot_z(5f64.to_radians());
    let r = if tilt {
        yaw * rot_x(1.5f64.to_radians()) * rot_y(-1f64.to_radians())
    } else {
        yaw
    };
    Sim3::new(1.02, r, Vec3::new(2.0, -2.0, 1.0))
}

/// The GT and a prediction in a frame off by `truth⁻¹`: two independent samples of the
/// terrain, the prediction with 2 cm of noise.
fn noisy_pair(truth: &Sim3, n: usize) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let gt = terrain(n, 1);
    let pred = observe(&terrain(n, 2), 0.02, &truth.inverse(), 3);
    (pred, gt)
}

struct Errors {
    rot_deg: f64,
    trans_m: f64,
    scale: f64,
}

fn errors(est: &Sim3, truth: &Sim3) -> Errors {
    Errors {
        rot_deg: rotation_angle_between(&est.r, &truth.r).to_degrees(),
        trans_m: (est.t - truth.t).norm(),
        scale: (est.s - truth.s).abs(),
    }
}

fn assert_recovered(r: &IcpResult, truth: &Sim3, what: &str) {
    let e = errors(&r.transform, truth);
    assert!(
        e.rot_deg < 0.01 && e.trans_m < 0.01 && e.scale < 1e-4,
        "{what}: rotation {}°, translation {} m, scale {} after {} iterations ({})",
        e.rot_deg,
        e.trans_m,
        e.scale,
        r.iterations_run,
        r.stop
    );
}

#[test]
fn converges_from_the_identity_without_cameras() {
    for tilt in [false, true] {
        let truth = truth(tilt);
        assert!((truth.t.norm() - 3.0).abs() < 1e-12);
        let (pred, gt) = noisy_pair(&truth, 20_000);
        let params = IcpParams::default();
        assert_eq!(params.iterations, IcpIterations::Converge);
        let r = icp_sim3(&pred, &gt, &params, Sim3::identity(), 0).unwrap();
        assert_eq!(r.stop, IcpStop::Converged, "tilt {tilt}");
        assert!(r.converged && r.last_step <= params.tolerance);
        assert!(r.iterations_run < params.max_iterations);
        assert_recovered(&r, &truth, &format!("converge, tilt {tilt}"));
    }
}

#[test]
fn the_paper_schedule_runs_exactly_8_iterations_and_stops_short_from_the_identity() {
    let truth = truth(false);
    let (pred, gt) = noisy_pair(&truth, 20_000);
    let r = icp_sim3(&pred, &gt, &IcpParams::paper(), Sim3::identity(), 0).unwrap();
    assert_eq!((r.iterations_run, r.stop), (8, IcpStop::Done));
    assert_eq!(r.schedule, IcpIterations::Fixed(8));
    assert!(!r.converged);
    // The shortfall the converging schedule removes (docs/evaluation.md).
    let e = errors(&r.transform, &truth);
    assert!(e.rot_deg > 4.0, "{}°", e.rot_deg);
}

#[test]
fn convergence_stops_well_before_the_cap_on_an_easy_case() {
    // The same points, 30 cm and 0.2° off: a few iterations, not the cap.
    let gt = terrain(20_000, 1);
    let truth = Sim3::new(1.0, rot_z(0.2f64.to_radians()), Vec3::new(0.3, 0.0, -0.1));
    let pred = observe(&gt, 0.0, &truth.inverse(), 3);
    let params = IcpParams::default();
    let r = icp_sim3(&pred, &gt, &params, Sim3::identity(), 0).unwrap();
    assert_eq!(r.stop, IcpStop::Converged);
    assert!(r.iterations_run <= 10, "{} iterations", r.iterations_run);
    let e = errors(&r.transform, &truth);
    assert!(
        e.rot_deg < 1e-4 && e.trans_m < 1e-4,
        "{}° {} m",
        e.rot_deg,
        e.trans_m
    );
    // A cap below that is reported as such.
    let capped = IcpParams {
        max_iterations: 2,
        ..params
    };
    let r = icp_sim3(&pred, &gt, &capped, Sim3::identity(), 0).unwrap();
    assert_eq!(
        (r.iterations_run, r.stop, r.converged),
        (2, IcpStop::Cap, false)
    );
}

#[test]
fn same_result_whatever_the_thread_count() {
    let truth = truth(true);
    let (pred, gt) = noisy_pair(&truth, 5_000);
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| icp_sim3(&pred, &gt, &IcpParams::default(), Sim3::identity(), 7))
            .unwrap()
    };
    let one = run(1);
    assert_eq!(one, run(3));
    assert_ne!(one.transform.r, Mat3::identity());
}

#[test]
fn camera_start_then_paper_iterations_reach_the_truth() {
    let truth = Sim3::new(
        1.02,
        rot_z(5f64.to_radians()) * rot_x(0.4f64.to_radians()) * rot_y(-0.3f64.to_radians()),
        Vec3::new(2.0, -2.0, 1.0),
    );
    let inv = truth.inverse();
    // The prediction: the GT surface in a frame off by truth⁻¹.
    let gt = terrain(60_000, 42);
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

    let r = icp_sim3(&pred, &gt, &IcpParams::paper(), start, 0).unwrap();
    assert_eq!(r.iterations_run, 8);
    assert_recovered(&r, &truth, "paper from the cameras");
    let r = icp_sim3(&pred, &gt, &IcpParams::default(), start, 0).unwrap();
    assert_eq!(r.stop, IcpStop::Converged);
    assert_recovered(&r, &truth, "converge from the cameras");
}
