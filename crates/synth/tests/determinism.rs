//! Same seed ⇒ byte-identical scene; different seed ⇒ a different scene.

mod common;

use geoff3d_synth::Preset;
use std::collections::BTreeMap;
use std::path::Path;

fn all_files(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

#[test]
fn same_seed_gives_byte_identical_scenes() {
    for preset in [Preset::Block, Preset::Corridor] {
        let (a, b, c) = (
            tempfile::tempdir().unwrap(),
            tempfile::tempdir().unwrap(),
            tempfile::tempdir().unwrap(),
        );
        let opts = common::options(preset, 11, 5, 48, 36);
        let names = common::generate(a.path(), &opts);
        common::generate(b.path(), &opts);
        let (fa, fb) = (all_files(a.path()), all_files(b.path()));
        // 5 views × (png, cam, npy) + scene.json.
        assert_eq!(fa.len(), 16);
        assert_eq!(
            names,
            vec![
                "00000.png",
                "00001.png",
                "00002.png",
                "00003.png",
                "00004.png"
            ]
        );
        assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
        for (k, v) in &fa {
            assert!(
                v == &fb[k],
                "{}: {k} differs between two runs with the same seed",
                preset.name()
            );
        }
        let meta: serde_json::Value = serde_json::from_slice(&fa["scene.json"]).unwrap();
        assert_eq!(meta["simulated"], true);
        assert_eq!(meta["preset"], preset.name());
        assert_eq!(meta["seed"], 11);
        assert_eq!(meta["generator"], "geoff3d-synth");
        assert!(meta["origin"]["lat"].is_number() && meta["ground_height"].is_number());
        common::generate(c.path(), &common::options(preset, 12, 5, 48, 36));
        let fc = all_files(c.path());
        assert!(
            fa["images/00000.png"] != fc["images/00000.png"],
            "another seed must give another scene"
        );
    }
}
