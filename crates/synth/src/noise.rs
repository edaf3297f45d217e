//! Hash-based value noise and fractal sums. Pure functions of (seed, position): the world and
//! its textures are the same whatever order pixels are rendered in.

use geoff3d_core::rng::splitmix64;

/// Uniform value in [0, 1) at integer lattice point (x, y, z) of stream `seed`.
fn lattice(seed: u64, x: i64, y: i64, z: i64) -> f64 {
    // One mixing round over a linear combination of the indices is enough for texture noise
    // (and four times cheaper than hashing each index separately).
    let k = seed
        ^ (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (z as u64).wrapping_mul(0x1656_67B1_9E37_79F9);
    (splitmix64(k) >> 11) as f64 / (1u64 << 53) as f64
}

/// `x.floor()` as an integer without a libm call (the hot path of every noise lookup).
#[inline]
pub fn floor_i64(x: f64) -> i64 {
    let i = x as i64;
    if (i as f64) > x {
        i - 1
    } else {
        i
    }
}

/// Smoothstep fade: C1-continuous interpolation weights.
fn fade(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

/// 2-D value noise in [0, 1), lattice spacing 1.
pub fn value2(seed: u64, x: f64, y: f64) -> f64 {
    let (ix, iy) = (floor_i64(x), floor_i64(y));
    let (fx, fy) = (fade(x - ix as f64), fade(y - iy as f64));
    let a = lattice(seed, ix, iy, 0);
    let b = lattice(seed, ix + 1, iy, 0);
    let c = lattice(seed, ix, iy + 1, 0);
    let d = lattice(seed, ix + 1, iy + 1, 0);
    let top = a + (b - a) * fx;
    let bottom = c + (d - c) * fx;
    top + (bottom - top) * fy
}

/// 3-D value noise in [0, 1), lattice spacing 1.
pub fn value3(seed: u64, x: f64, y: f64, z: f64) -> f64 {
    let (ix, iy, iz) = (floor_i64(x), floor_i64(y), floor_i64(z));
    let (fx, fy, fz) = (
        fade(x - ix as f64),
        fade(y - iy as f64),
        fade(z - iz as f64),
    );
    let mut layer = [0.0; 2];
    for (k, out) in layer.iter_mut().enumerate() {
        let k = k as i64;
        let a = lattice(seed, ix, iy, iz + k);
        let b = lattice(seed, ix + 1, iy, iz + k);
        let c = lattice(seed, ix, iy + 1, iz + k);
        let d = lattice(seed, ix + 1, iy + 1, iz + k);
        let top = a + (b - a) * fx;
        let bottom = c + (d - c) * fx;
        *out = top + (bottom - top) * fy;
    }
    layer[0] + (layer[1] - layer[0]) * fz
}

/// Fractal sum of `octaves` 2-D value-noise layers (each twice the frequency, half the
/// amplitude), normalised to [0, 1). `wavelength` is that of the first octave.
pub fn fbm2(seed: u64, x: f64, y: f64, wavelength: f64, octaves: u32) -> f64 {
    let (mut sum, mut norm, mut amp, mut freq) = (0.0, 0.0, 1.0, 1.0 / wavelength);
    for o in 0..octaves {
        sum += amp * value2(seed.wrapping_add(o as u64 * 7919), x * freq, y * freq);
        norm += amp;
        amp *= 0.5;
        freq *= 2.0;
    }
    sum / norm
}

/// Fractal sum of 3-D value noise, normalised to [0, 1).
pub fn fbm3(seed: u64, p: [f64; 3], wavelength: f64, octaves: u32) -> f64 {
    let (mut sum, mut norm, mut amp, mut freq) = (0.0, 0.0, 1.0, 1.0 / wavelength);
    for o in 0..octaves {
        sum += amp
            * value3(
                seed.wrapping_add(o as u64 * 7919),
                p[0] * freq,
                p[1] * freq,
                p[2] * freq,
            );
        norm += amp;
        amp *= 0.5;
        freq *= 2.0;
    }
    sum / norm
}

/// Uniform value in [0, 1) for an integer cell (hash of its indices): per-object randomness
/// (a roof colour, a window lit or not) without a generator.
pub fn cell_hash(seed: u64, x: i64, y: i64, z: i64) -> f64 {
    lattice(seed ^ 0xA5A5_5A5A_DEAD_BEEF, x, y, z)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_bounded_continuous_and_seeded() {
        let mut prev = value2(3, 0.0, 0.3);
        for i in 1..2000 {
            let x = i as f64 * 0.005;
            let v = value2(3, x, 0.3);
            assert!((0.0..1.0).contains(&v));
            // Lipschitz: smoothstep value noise changes at most 1.5 per unit step.
            assert!((v - prev).abs() <= 1.5 * 0.005 + 1e-12, "jump at {x}");
            prev = v;
        }
        assert_eq!(value2(3, 1.7, 2.2), value2(3, 1.7, 2.2));
        assert_ne!(value2(3, 1.7, 2.2), value2(4, 1.7, 2.2));
        // At lattice points value noise equals the lattice value.
        assert_eq!(value3(9, 2.0, -3.0, 5.0), lattice(9, 2, -3, 5));
        for x in [-2.5, -2.0, -0.1, 0.0, 0.7, 3.0, 1e6 + 0.5] {
            assert_eq!(floor_i64(x), x.floor() as i64);
        }
        let f = fbm2(1, 12.3, -4.5, 50.0, 5);
        assert!((0.0..1.0).contains(&f));
    }
}
