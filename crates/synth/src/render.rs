//! The ray caster: one ray per pixel centre (`Pinhole::pixel_ray`), Lambertian shading under a
//! sun plus sky light, exact z-depth (the hit's camera-frame z; sky = 0).

use crate::texture::albedo;
use crate::world::{Hit, World};
use geoff3d_core::predictor::{Map2, RgbImage};
use geoff3d_core::{Pinhole, Se3, Vec3};
use rayon::prelude::*;

/// Lighting of the renderer.
#[derive(Clone, Copy, Debug)]
pub struct Lighting {
    /// Unit vector towards the sun (scene frame).
    pub sun: Vec3,
    /// Fraction of light that does not depend on the surface orientation.
    pub ambient: f64,
}

impl Default for Lighting {
    fn default() -> Self {
        // Sun from the south-east, 50° above the horizon.
        let (el, az) = (50f64.to_radians(), 135f64.to_radians());
        Lighting {
            sun: Vec3::new(az.sin() * el.cos(), az.cos() * el.cos(), el.sin()),
            ambient: 0.35,
        }
    }
}

/// A rendered view: RGB and z-depth (metres, 0 = sky).
pub struct Rendered {
    pub rgb: RgbImage,
    pub depth: Map2,
}

/// Linear value to 8 bits with a display gamma of 2 (a square root: close to sRGB's 2.2 for
/// the mid-tones and much cheaper than `powf`).
pub fn to_u8(x: f64) -> u8 {
    (x.clamp(0.0, 1.0).sqrt() * 255.0 + 0.5) as u8
}

fn sky(d_world: &Vec3) -> [f64; 3] {
    let up = (d_world.z / d_world.norm()).clamp(0.0, 1.0);
    [0.55 - 0.25 * up, 0.7 - 0.2 * up, 0.9 - 0.05 * up]
}

/// Linear colour of the surface hit at `p` by a ray along `d`: Lambertian under the sun plus
/// ambient light, so it does not depend on where the surface is seen from.
pub fn shade(world: &World, light: &Lighting, hit: &Hit, p: &Vec3, d: &Vec3) -> [f64; 3] {
    // Faces are seen from the ray's side.
    let n = if hit.normal.dot(d) > 0.0 {
        -hit.normal
    } else {
        hit.normal
    };
    let a = albedo(world, hit.material, p, &n);
    let s = light.ambient + (1.0 - light.ambient) * n.dot(&light.sun).max(0.0);
    [a[0] * s, a[1] * s, a[2] * s]
}

/// Render one row `v` into the given slices.
fn render_row(
    world: &World,
    c2w: &Se3,
    k: &Pinhole,
    light: &Lighting,
    v: u32,
    rgb: &mut [u8],
    depth: &mut [f32],
) {
    let o = c2w.t;
    for u in 0..k.width {
        let ray_cam = k.pixel_ray(u, v);
        let d = c2w.r * ray_cam;
        let (colour, z) = match world.intersect(&o, &d) {
            Some(hit) => (shade(world, light, &hit, &(o + d * hit.t), &d), hit.t),
            None => (sky(&d), 0.0),
        };
        let i = u as usize;
        rgb[3 * i] = to_u8(colour[0]);
        rgb[3 * i + 1] = to_u8(colour[1]);
        rgb[3 * i + 2] = to_u8(colour[2]);
        // The ray has camera-frame z = 1, so the ray parameter is the z-depth.
        depth[i] = z as f32;
    }
}

/// Render a view with rows in parallel. Each pixel is a pure function of the world and the
/// camera, so the result does not depend on thread scheduling.
pub fn render(world: &World, c2w: &Se3, k: &Pinhole, light: &Lighting) -> Rendered {
    let (w, h) = (k.width as usize, k.height as usize);
    let mut rgb = vec![0u8; w * h * 3];
    let mut depth = vec![0f32; w * h];
    rgb.par_chunks_mut(w * 3)
        .zip(depth.par_chunks_mut(w))
        .enumerate()
        .for_each(|(v, (row_rgb, row_d))| {
            render_row(world, c2w, k, light, v as u32, row_rgb, row_d);
        });
    Rendered {
        rgb: RgbImage {
            width: k.width,
            height: k.height,
            data: rgb,
        },
        depth: Map2 {
            width: k.width,
            height: k.height,
            data: depth,
        },
    }
}
