//! Write a generated scene in the ordinary benchmark layout: `images/*.png`, `cams/*.txt`
//! (ground-truth cameras, MVSNet format), `depth/*.npy` (ground-truth z-depth, 0 = sky) and
//! `scene.json` (labelled simulated).

use crate::error::SynthError;
use crate::generate::{plan_scene, SynthOptions, SynthScene};
use crate::render::{render, Lighting};
use geoff3d_core::predictor::RgbImage;
use geoff3d_io::scene::SceneMeta;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// What was written.
#[derive(Clone, Debug)]
pub struct WrittenScene {
    pub root: PathBuf,
    pub names: Vec<String>,
    pub meta: SceneMeta,
}

/// Image stem of view `i`: zero-padded acquisition index (natural and lexical order agree).
pub fn view_stem(i: usize, n: usize) -> String {
    let digits = n.saturating_sub(1).to_string().len().max(5);
    format!("{i:0digits$}")
}

/// Encode RGB as PNG bytes (fixed encoder settings, so bytes are reproducible).
pub fn encode_png(img: &RgbImage, path: &Path) -> Result<Vec<u8>, SynthError> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder as _;
    let mut out = Vec::new();
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Adaptive)
        .write_image(
            &img.data,
            img.width,
            img.height,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| SynthError::Image {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    Ok(out)
}

fn create_dir(p: &Path) -> Result<(), SynthError> {
    std::fs::create_dir_all(p).map_err(|e| SynthError::io(p, e))
}

/// `scene.json` of a generated scene.
pub fn scene_meta(scene: &SynthScene) -> SceneMeta {
    let mut extra = serde_json::Map::new();
    extra.insert(
        "note".into(),
        "Simulated scene: procedural terrain, buildings and trees rendered by ray casting; cams/ and depth/ are exact ground truth.".into(),
    );
    extra.insert("hfov_deg".into(), scene.intrinsics.hfov_deg().into());
    SceneMeta {
        origin: Some(scene.origin),
        ground_height: Some(scene.ground_height),
        simulated: true,
        preset: Some(scene.options.preset.name().to_string()),
        seed: Some(scene.options.seed),
        generator: Some(crate::GENERATOR.to_string()),
        generator_version: Some(crate::GENERATOR_VERSION.to_string()),
        extra,
    }
}

/// Render every view of `scene` and write the scene directory at `out`. `on_view` is called
/// once per finished view (for a progress bar), from worker threads.
pub fn write_scene(
    scene: &SynthScene,
    out: &Path,
    on_view: &(dyn Fn() + Sync),
) -> Result<WrittenScene, SynthError> {
    let (images, cams, depth) = (out.join("images"), out.join("cams"), out.join("depth"));
    for d in [out, &images, &cams, &depth] {
        create_dir(d)?;
    }
    let n = scene.poses.len();
    let names: Vec<String> = (0..n).map(|i| format!("{}.png", view_stem(i, n))).collect();
    let light = Lighting::default();
    // Views in parallel, each written to its own files: the bytes of every file depend only on
    // the view, never on which thread rendered it or when.
    (0..n)
        .into_par_iter()
        .try_for_each(|i| -> Result<(), SynthError> {
            let stem = view_stem(i, n);
            let pose = &scene.poses[i];
            let r = render(&scene.world, pose, &scene.intrinsics, &light);
            let png_path = images.join(format!("{stem}.png"));
            let png = encode_png(&r.rgb, &png_path)?;
            std::fs::write(&png_path, png).map_err(|e| SynthError::io(&png_path, e))?;
            geoff3d_io::cams::write_cam(
                &cams.join(format!("{stem}.txt")),
                pose,
                &scene.intrinsics,
            )?;
            geoff3d_io::npy::write_npy(&depth.join(format!("{stem}.npy")), &r.depth)?;
            on_view();
            Ok(())
        })?;
    let meta = scene_meta(scene);
    let json_path = out.join("scene.json");
    let text = serde_json::to_string_pretty(&meta).expect("scene metadata serialises");
    std::fs::write(&json_path, text + "\n").map_err(|e| SynthError::io(&json_path, e))?;
    Ok(WrittenScene {
        root: out.to_path_buf(),
        names,
        meta,
    })
}

/// Plan, render and write a scene: what `geoff3d synth` does. `on_planned(n)` is told the
/// number of views before rendering starts.
pub fn generate_scene(
    options: &SynthOptions,
    out: &Path,
    on_planned: &dyn Fn(usize),
    on_view: &(dyn Fn() + Sync),
) -> Result<WrittenScene, SynthError> {
    let scene = plan_scene(options)?;
    on_planned(scene.poses.len());
    write_scene(&scene, out, on_view)
}
