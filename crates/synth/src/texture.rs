//! Procedural albedo of every material, a pure function of the world position so that the
//! same surface point looks the same from every view (what image matching relies on).

use crate::noise::{cell_hash, fbm2, fbm3, floor_i64};
use crate::world::{Material, World};
use geoff3d_core::Vec3;

fn mix(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    let t = t.clamp(0.0, 1.0);
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

fn tint(t: [f32; 3]) -> [f64; 3] {
    [t[0] as f64, t[1] as f64, t[2] as f64]
}

/// Albedo (linear RGB in [0, 1]) of the surface at `p` with unit normal `n`.
pub fn albedo(world: &World, material: Material, p: &Vec3, n: &Vec3) -> [f64; 3] {
    let seed = world.seed;
    match material {
        Material::Ground => ground(world, p),
        Material::Roof { tint: t, gabled } => {
            let base = tint(t);
            let detail = fbm2(seed ^ 0x1234, p.x, p.y, 3.0, 3);
            if gabled {
                // Tile courses run along the ridge: stripes across the slope direction.
                let across = if n.x.abs() > n.y.abs() { p.x } else { p.y };
                let course =
                    0.85 + 0.15 * ((across * std::f64::consts::TAU / 0.9).sin() * 0.5 + 0.5);
                scale(base, course * (0.8 + 0.4 * detail))
            } else {
                // Flat roofs: membrane panels with seams, vents as dark squares.
                let (px, py) = (floor_i64(p.x / 3.0), floor_i64(p.y / 3.0));
                let panel = 0.85 + 0.3 * cell_hash(seed, px, py, 11);
                let seam = if (p.x / 3.0).fract().abs() < 0.05 || (p.y / 3.0).fract().abs() < 0.05 {
                    0.7
                } else {
                    1.0
                };
                let vent = if cell_hash(
                    seed,
                    (p.x / 2.0).floor() as i64,
                    (p.y / 2.0).floor() as i64,
                    12,
                ) < 0.03
                {
                    0.35
                } else {
                    1.0
                };
                scale(base, panel * seam * vent * (0.8 + 0.4 * detail))
            }
        }
        Material::Wall { tint: t } => {
            // Windows: floors every 3 m, bays every 2.5 m along the wall.
            let along = if n.x.abs() > n.y.abs() { p.y } else { p.x };
            let (fu, fz) = ((along / 2.5).rem_euclid(1.0), (p.z / 3.0).rem_euclid(1.0));
            let window = fu > 0.25 && fu < 0.75 && fz > 0.3 && fz < 0.8;
            let base = tint(t);
            let detail = 0.85 + 0.3 * fbm3(seed ^ 0x999, [p.x, p.y, p.z], 2.0, 2);
            if window {
                let lit = cell_hash(
                    seed,
                    (along / 2.5).floor() as i64,
                    (p.z / 3.0).floor() as i64,
                    13,
                );
                scale([0.15, 0.18, 0.22], 0.8 + 0.6 * lit)
            } else {
                scale(base, detail)
            }
        }
        Material::Tree { tint: t } => {
            let leaves = fbm3(seed ^ 0x4321, [p.x, p.y, p.z], 0.8, 3);
            scale(tint(t), 0.6 + 0.8 * leaves)
        }
    }
}

fn ground(world: &World, p: &Vec3) -> [f64; 3] {
    let seed = world.seed;
    let fine = fbm2(seed ^ 0xF1, p.x, p.y, 1.5, 3);
    let d = world.street_distance(p.x, p.y);
    let half = 0.5 * world.settings.street_width;
    if d < half {
        // Asphalt with a dashed centre line and kerbs.
        let asphalt = 0.22 + 0.08 * fine;
        let dash = ((p.x + p.y) / 3.0).rem_euclid(1.0) < 0.5;
        if d < 0.12 && dash {
            return [0.85, 0.85, 0.8];
        }
        if d > half - 0.4 {
            return [0.6, 0.6, 0.58];
        }
        return [asphalt, asphalt, asphalt * 1.05];
    }
    // Fields and lawns: large patches of grass, soil and crops, with fine texture.
    let patch = fbm2(seed ^ 0xF2, p.x, p.y, 80.0, 2);
    let grass = [0.22, 0.38, 0.14];
    let soil = [0.42, 0.33, 0.22];
    let crop = [0.45, 0.48, 0.2];
    let field = (cell_hash(seed, floor_i64(p.x / 45.0), floor_i64(p.y / 45.0), 21) * 3.0) as usize;
    let rows = 0.85 + 0.15 * ((p.x + 0.3 * p.y) * std::f64::consts::TAU / 2.0).sin();
    let base = match field {
        0 => mix(grass, soil, patch),
        1 => scale(crop, rows),
        _ => mix(soil, grass, 0.3 + 0.4 * patch),
    };
    scale(base, 0.75 + 0.5 * fine)
}
