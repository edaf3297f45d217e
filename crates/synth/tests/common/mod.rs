//! Helpers shared by the integration tests: generate a small scene into a temporary directory
//! and read its ground truth back from the written files.
#![allow(dead_code)]

use geoff3d_core::predictor::Map2;
use geoff3d_core::{Pinhole, Se3};
use geoff3d_io::scene::{Frame, Scene, SceneKind, SceneMeta, View};
use geoff3d_synth::{generate_scene, Preset, SynthOptions};
use std::path::{Path, PathBuf};

pub fn options(preset: Preset, seed: u64, views: usize, width: u32, height: u32) -> SynthOptions {
    let mut o = SynthOptions::new(preset, seed);
    o.views = Some(views);
    o.width = width;
    o.height = height;
    o
}

pub fn generate(dir: &Path, opts: &SynthOptions) -> Vec<String> {
    generate_scene(opts, dir, &|_| {}, &|| {})
        .expect("scene generates")
        .names
}

/// Ground truth of one written view.
pub struct GtFiles {
    pub name: String,
    pub c2w: Se3,
    pub k: Pinhole,
    pub depth: Map2,
    pub depth_path: PathBuf,
}

pub fn read_gt(dir: &Path, names: &[String]) -> Vec<GtFiles> {
    names
        .iter()
        .map(|name| {
            let stem = geoff3d_io::natural::stem(name);
            let cam =
                geoff3d_io::cams::read_cam(&dir.join("cams").join(format!("{stem}.txt"))).unwrap();
            let depth_path = dir.join("depth").join(format!("{stem}.npy"));
            let depth = geoff3d_io::npy::read_npy(&depth_path).unwrap();
            GtFiles {
                name: name.clone(),
                c2w: cam.c2w,
                k: cam.k,
                depth,
                depth_path,
            }
        })
        .collect()
}

/// The `Scene` a loader would build from the written files (GT cameras, intrinsics, depth).
pub fn scene_from_files(dir: &Path, names: &[String]) -> Scene {
    let meta: SceneMeta =
        serde_json::from_str(&std::fs::read_to_string(dir.join("scene.json")).unwrap()).unwrap();
    let views = read_gt(dir, names)
        .into_iter()
        .map(|g| {
            let mut v = View::new(g.name.clone());
            v.image_path = Some(dir.join("images").join(&g.name));
            v.width = g.k.width;
            v.height = g.k.height;
            v.intrinsics = Some(g.k);
            v.gt_c2w = Some(g.c2w);
            v.translation_prior = Some(g.c2w.t);
            v.depth_path = Some(g.depth_path);
            v
        })
        .collect();
    Scene {
        root: dir.to_path_buf(),
        kind: SceneKind::Benchmark,
        frame: Frame::Enu {
            origin: meta.origin.unwrap(),
        },
        meta,
        views,
        notes: Vec::new(),
        warnings: Vec::new(),
    }
}
