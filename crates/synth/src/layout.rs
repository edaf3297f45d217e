//! Camera layouts of the presets, in the scene frame before the terrain is known: positions
//! are given with a height *above ground*; [`crate::generate`] adds the ground height.

use geoff3d_core::rng::{normal, rng_for, Stage};
use geoff3d_core::rotation::c2w_from_yaw_pitch_roll_deg;
use geoff3d_core::{Mat3, Pinhole, Vec3};
use rand::Rng as _;

/// One planned camera: XY position, height above the ground reference, attitude.
#[derive(Clone, Copy, Debug)]
pub struct PlannedCamera {
    pub xy: [f64; 2],
    pub height_above_ground: f64,
    pub rotation: Mat3,
}

/// Settings of the multi-strip `block` survey.
#[derive(Clone, Debug)]
pub struct BlockLayout {
    pub views: usize,
    pub altitude: f64,
    pub forward_overlap: f64,
    pub side_overlap: f64,
    /// Gimbal pitch (−90 = nadir).
    pub pitch_deg: f64,
}

/// Settings of the `corridor` line.
#[derive(Clone, Debug)]
pub struct CorridorLayout {
    pub views: usize,
    pub altitude: f64,
    /// Distance between consecutive exposures (m).
    pub spacing: f64,
    /// Amplitude (m) and wavelength (m) of the lateral wiggle.
    pub wiggle: f64,
    pub wiggle_wavelength: f64,
    /// Amplitude (m) of the slow altitude change.
    pub altitude_drift: f64,
    pub pitch_deg: f64,
}

/// Small attitude and position jitter of a real flight (gimbal and GNSS-controlled autopilot).
fn jitter(seed: u64, i: usize) -> (f64, f64, f64, [f64; 3]) {
    let mut r = rng_for(seed, Stage::Synth, 2_000_000 + i as u64);
    let (dyaw, dpitch, droll) = (
        1.0 * normal(&mut r),
        0.7 * normal(&mut r),
        0.7 * normal(&mut r),
    );
    let dp = [
        0.4 * normal(&mut r),
        0.4 * normal(&mut r),
        0.3 * normal(&mut r),
    ];
    (dyaw, dpitch, droll, dp)
}

/// Lawnmower survey: strips along north, alternating direction, spaced for the requested
/// overlaps of a nadir footprint; about `views` positions are laid out and exactly `views`
/// are taken in acquisition order.
pub fn block(seed: u64, cfg: &BlockLayout, k: &Pinhole) -> Vec<PlannedCamera> {
    // Nadir footprint: image x spans east (across-track), image y spans north (along-track).
    let across = cfg.altitude * k.width as f64 / k.fx;
    let along = cfg.altitude * k.height as f64 / k.fy;
    let step = (1.0 - cfg.forward_overlap) * along;
    let strip_gap = (1.0 - cfg.side_overlap) * across;
    // Roughly square area: per_strip · step ≈ strips · strip_gap.
    let strips = ((cfg.views as f64 * step / strip_gap).sqrt().round() as usize).max(1);
    let per_strip = cfg.views.div_ceil(strips).max(1);
    let (len, width) = (
        (per_strip - 1) as f64 * step,
        (strips - 1) as f64 * strip_gap,
    );
    let mut out = Vec::with_capacity(strips * per_strip);
    for s in 0..strips {
        let north = s % 2 == 0;
        for i in 0..per_strip {
            let n = out.len();
            let (dyaw, dpitch, droll, dp) = jitter(seed, n);
            let y = if north {
                i as f64 * step
            } else {
                len - i as f64 * step
            } - 0.5 * len;
            let x = s as f64 * strip_gap - 0.5 * width;
            let yaw = if north { 0.0 } else { 180.0 };
            let pitch = (cfg.pitch_deg + dpitch).clamp(-90.0, 0.0);
            out.push(PlannedCamera {
                xy: [x + dp[0], y + dp[1]],
                height_above_ground: cfg.altitude + dp[2],
                rotation: c2w_from_yaw_pitch_roll_deg(yaw + dyaw, pitch, droll),
            });
        }
    }
    out.truncate(cfg.views);
    out
}

/// A long near-collinear line with a gentle lateral wiggle and slow altitude changes, heading
/// drawn from the seed; cameras look forward along the line at `pitch_deg`.
pub fn corridor(seed: u64, cfg: &CorridorLayout) -> Vec<PlannedCamera> {
    let mut r = rng_for(seed, Stage::Synth, 3);
    let heading: f64 = r.gen_range(15.0..75.0);
    let (phase_w, phase_a): (f64, f64) = (
        r.gen_range(0.0..std::f64::consts::TAU),
        r.gen_range(0.0..std::f64::consts::TAU),
    );
    let h = heading.to_radians();
    let fwd = [h.sin(), h.cos()];
    let left = [-fwd[1], fwd[0]];
    let total = (cfg.views.max(1) - 1) as f64 * cfg.spacing;
    let tau = std::f64::consts::TAU;
    (0..cfg.views)
        .map(|i| {
            let s = i as f64 * cfg.spacing - 0.5 * total;
            let lateral = cfg.wiggle * (tau * s / cfg.wiggle_wavelength + phase_w).sin();
            // Heading follows the wiggle's tangent.
            let slope = cfg.wiggle * tau / cfg.wiggle_wavelength
                * (tau * s / cfg.wiggle_wavelength + phase_w).cos();
            let (dyaw, dpitch, droll, dp) = jitter(seed, i);
            let alt = cfg.altitude
                + cfg.altitude_drift * (tau * s / (1.7 * cfg.wiggle_wavelength) + phase_a).sin();
            let yaw = heading - slope.atan().to_degrees() + dyaw;
            let pitch = (cfg.pitch_deg + dpitch).clamp(-90.0, 0.0);
            PlannedCamera {
                xy: [
                    s * fwd[0] + lateral * left[0] + dp[0],
                    s * fwd[1] + lateral * left[1] + dp[1],
                ],
                height_above_ground: alt + dp[2],
                rotation: c2w_from_yaw_pitch_roll_deg(yaw, pitch, droll),
            }
        })
        .collect()
}

/// XY box that every planned view sees (its ground footprint at `ground_z` = 0 relief plus a
/// margin for buildings and terrain), used to size the world.
pub fn world_extent(cams: &[PlannedCamera], k: &Pinhole, margin: f64) -> ([f64; 2], [f64; 2]) {
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    let corners = [
        (0.0, 0.0),
        (k.width as f64, 0.0),
        (0.0, k.height as f64),
        (k.width as f64, k.height as f64),
    ];
    for c in cams {
        let o = Vec3::new(c.xy[0], c.xy[1], c.height_above_ground);
        let mut grow = |p: Vec3| {
            lo = [lo[0].min(p.x), lo[1].min(p.y)];
            hi = [hi[0].max(p.x), hi[1].max(p.y)];
        };
        grow(o);
        for (x, y) in corners {
            let d = c.rotation * k.ray_at(x, y);
            // Rays near or above the horizon are cut at 4× the height above ground.
            let reach = 4.0 * c.height_above_ground;
            let t = if d.z < -1e-6 {
                (c.height_above_ground / -d.z).min(reach / d.xy().norm().max(1e-9))
            } else {
                reach / d.xy().norm().max(1e-9)
            };
            grow(o + d * t);
        }
    }
    (
        [lo[0] - margin, lo[1] - margin],
        [hi[0] + margin, hi[1] + margin],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn block_takes_exactly_n_views_in_alternating_strips() {
        let k = Pinhole::from_hfov_deg(70.0, 518, 392);
        let cfg = BlockLayout {
            views: 250,
            altitude: 100.0,
            forward_overlap: 0.75,
            side_overlap: 0.6,
            pitch_deg: -90.0,
        };
        let cams = block(1, &cfg, &k);
        assert_eq!(cams.len(), 250);
        // Consecutive views of the first strip move north by about the forward step.
        let along = 100.0 * 392.0 / k.fy;
        let dy = cams[1].xy[1] - cams[0].xy[1];
        assert!((dy - 0.25 * along).abs() < 2.0, "forward step {dy}");
        // The camera looks down.
        assert!(cams[0].rotation.column(2).z < -0.99);
        let cfg_c = CorridorLayout {
            views: 300,
            altitude: 90.0,
            spacing: 2.5,
            wiggle: 4.0,
            wiggle_wavelength: 600.0,
            altitude_drift: 5.0,
            pitch_deg: -60.0,
        };
        let line = corridor(2, &cfg_c);
        assert_eq!(line.len(), 300);
        let span = ((line[299].xy[0] - line[0].xy[0]).powi(2)
            + (line[299].xy[1] - line[0].xy[1]).powi(2))
        .sqrt();
        assert!((span - 299.0 * 2.5).abs() < 10.0);
    }
}
