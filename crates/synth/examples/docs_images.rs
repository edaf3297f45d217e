//! Pictures for docs/synthetic.md: for each preset one rendered view, its depth and a top
//! view of the camera layout, written as small PNGs to `docs/img/` (or the given folder).
//! Run with `cargo run --release -p geoff3d-synth --example docs_images [-- OUT_DIR]`.

use geoff3d_core::predictor::RgbImage;
use geoff3d_core::Vec3;
use geoff3d_synth::render::{render, Lighting};
use geoff3d_synth::texture::albedo;
use geoff3d_synth::{plan_scene, Preset, SynthOptions, SynthScene};
use std::path::{Path, PathBuf};

fn save(img: &RgbImage, path: &Path) -> Result<(), Box<dyn std::error::Error>> {
    image::save_buffer(
        path,
        &img.data,
        img.width,
        img.height,
        image::ExtendedColorType::Rgb8,
    )?;
    println!(
        "{} ({} KB)",
        path.display(),
        std::fs::metadata(path)?.len() / 1024
    );
    Ok(())
}

/// Depth as a colour ramp (near = yellow, far = blue), sky black.
fn depth_picture(depth: &[f32], w: u32, h: u32) -> RgbImage {
    let valid: Vec<f64> = depth
        .iter()
        .filter(|z| **z > 0.0)
        .map(|z| *z as f64)
        .collect();
    let lo = geoff3d_core::stats::quantile(&valid, 0.02).unwrap_or(0.0);
    let hi = geoff3d_core::stats::quantile(&valid, 0.98)
        .unwrap_or(1.0)
        .max(lo + 1e-6);
    let mut data = Vec::with_capacity(depth.len() * 3);
    for z in depth {
        if *z <= 0.0 {
            data.extend_from_slice(&[0, 0, 0]);
            continue;
        }
        let t = ((*z as f64 - lo) / (hi - lo)).clamp(0.0, 1.0);
        let c = [1.0 - 0.8 * t, 0.9 - 0.6 * t, 0.2 + 0.7 * t];
        data.extend(c.iter().map(|v| (v * 255.0) as u8));
    }
    RgbImage {
        width: w,
        height: h,
        data,
    }
}

/// Orthographic top view of the world with the camera centres (red, first one green) joined
/// in acquisition order.
fn layout_picture(scene: &SynthScene, max_side: u32) -> RgbImage {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &scene.poses {
        lo = [lo[0].min(p.t.x), lo[1].min(p.t.y)];
        hi = [hi[0].max(p.t.x), hi[1].max(p.t.y)];
    }
    let pad = 80.0;
    let (lo, hi) = ([lo[0] - pad, lo[1] - pad], [hi[0] + pad, hi[1] + pad]);
    let m_per_px = ((hi[0] - lo[0]).max(hi[1] - lo[1])) / max_side as f64;
    let (w, h) = (
        ((hi[0] - lo[0]) / m_per_px) as u32,
        ((hi[1] - lo[1]) / m_per_px) as u32,
    );
    let light = Lighting::default();
    let down = Vec3::new(0.0, 0.0, -1.0);
    let mut data = vec![0u8; (w * h * 3) as usize];
    for v in 0..h {
        for u in 0..w {
            let x = lo[0] + (u as f64 + 0.5) * m_per_px;
            let y = hi[1] - (v as f64 + 0.5) * m_per_px;
            let o = Vec3::new(x, y, 2000.0);
            let c = match scene.world.intersect(&o, &down) {
                Some(hit) => {
                    let p = o + down * hit.t;
                    let a = albedo(&scene.world, hit.material, &p, &hit.normal);
                    let s =
                        light.ambient + (1.0 - light.ambient) * hit.normal.dot(&light.sun).max(0.0);
                    [a[0] * s, a[1] * s, a[2] * s]
                }
                None => [0.0; 3],
            };
            let i = ((v * w + u) * 3) as usize;
            for k in 0..3 {
                data[i + k] = geoff3d_synth::render::to_u8(c[k]);
            }
        }
    }
    let mut img = RgbImage {
        width: w,
        height: h,
        data,
    };
    let to_px = |p: &Vec3| ((p.x - lo[0]) / m_per_px, (hi[1] - p.y) / m_per_px);
    let dot = |img: &mut RgbImage, x: f64, y: f64, r: i64, c: [u8; 3]| {
        for dy in -r..=r {
            for dx in -r..=r {
                let (px, py) = (x as i64 + dx, y as i64 + dy);
                if px >= 0
                    && py >= 0
                    && (px as u32) < img.width
                    && (py as u32) < img.height
                    && dx * dx + dy * dy <= r * r
                {
                    let i = ((py as u32 * img.width + px as u32) * 3) as usize;
                    img.data[i..i + 3].copy_from_slice(&c);
                }
            }
        }
    };
    for pair in scene.poses.windows(2) {
        let (a, b) = (to_px(&pair[0].t), to_px(&pair[1].t));
        let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            dot(
                &mut img,
                a.0 + (b.0 - a.0) * t,
                a.1 + (b.1 - a.1) * t,
                0,
                [250, 220, 60],
            );
        }
    }
    for (i, p) in scene.poses.iter().enumerate() {
        let (x, y) = to_px(&p.t);
        dot(
            &mut img,
            x,
            y,
            if i == 0 { 4 } else { 1 },
            if i == 0 { [40, 230, 60] } else { [230, 40, 40] },
        );
    }
    img
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out: PathBuf = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/img")));
    std::fs::create_dir_all(&out)?;
    for preset in [Preset::Block, Preset::Corridor] {
        let mut opts = SynthOptions::new(preset, 1);
        // Half the default size keeps the pictures small.
        opts.width = 388;
        opts.height = 294;
        let scene = plan_scene(&opts)?;
        let view = scene.poses.len() / 3;
        let r = render(
            &scene.world,
            &scene.poses[view],
            &scene.intrinsics,
            &Lighting::default(),
        );
        let name = preset.name();
        save(&r.rgb, &out.join(format!("synth_{name}_view.png")))?;
        save(
            &depth_picture(&r.depth.data, r.depth.width, r.depth.height),
            &out.join(format!("synth_{name}_depth.png")),
        )?;
        save(
            &layout_picture(&scene, 360),
            &out.join(format!("synth_{name}_layout.png")),
        )?;
    }
    Ok(())
}
