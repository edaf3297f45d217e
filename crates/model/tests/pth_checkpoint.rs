//! PyTorch `.pth` checkpoints (zip format of `torch.save`): the state dict under `model` (the
//! layout of GeoFF3D's training checkpoints) or bare. The fixtures in `tests/fixtures/` hold the
//! tiny Pi3 parity weights unchanged (`scripts/make_pth_fixture.py`); they must load bit for bit
//! like the safetensors file and give the same forward pass, and broken files must give a typed
//! error that names the file.

mod common;

use common::*;

use candle_core::{DType, Device, Tensor};
use geoff3d_model::params::WeightFile;
use geoff3d_model::runner::{load_network, read_inputs};
use geoff3d_model::{ModelConfig, ModelError, Outputs, Trace};
use std::path::{Path, PathBuf};

fn pth(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures")).join(name)
}

fn pi3_tiny() -> PathBuf {
    fixture("pi3_tiny")
}

const CHECKPOINTS: [&str; 2] = ["pi3_tiny_model_key.pth", "pi3_tiny_bare.pth"];

fn bits(t: &Tensor) -> Vec<u32> {
    t.flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap()
        .iter()
        .map(|v| v.to_bits())
        .collect()
}

#[test]
fn pth_tensors_equal_the_safetensors_bit_for_bit() {
    let reference = WeightFile::open(&pi3_tiny().join("weights.safetensors")).unwrap();
    assert!(reference.entries().len() > 100);
    for name in CHECKPOINTS {
        let file = WeightFile::open(&pth(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        // Same names (the `_metadata` of the state dict and the other top-level entries of
        // the checkpoint are not tensors), shapes and stored dtype.
        assert_eq!(file.entries(), reference.entries(), "{name}: tensor list");
        for e in reference.entries() {
            assert_eq!(e.dtype, DType::F32);
            let want = reference.load(&e.name, &Device::Cpu).unwrap();
            let have = file.load(&e.name, &Device::Cpu).unwrap();
            assert_eq!(have.dims(), want.dims(), "{name}: {}", e.name);
            assert!(bits(&have) == bits(&want), "{name}: {} differs", e.name);
        }
    }
}

fn forward(weights: &Path) -> Outputs {
    let dir = pi3_tiny();
    let cfg = ModelConfig::from_preset_or_file(dir.join("config.json").to_str().unwrap()).unwrap();
    let (net, report) = load_network(&cfg, weights, &Device::Cpu).unwrap();
    assert!(report.missing.is_empty() && report.mismatched.is_empty());
    assert!(
        report.unexpected.is_empty(),
        "{}: unexpected {:?}",
        weights.display(),
        report.unexpected
    );
    let inputs = read_inputs(&dir.join("inputs.safetensors"), &Device::Cpu).unwrap();
    net.forward(&inputs, &mut Trace::off()).unwrap()
}

#[test]
fn pth_forward_pass_equals_the_safetensors_forward_pass() {
    let want = forward(&pi3_tiny().join("weights.safetensors"));
    assert!(want.contains_key("points") && want.contains_key("camera_poses"));
    for name in CHECKPOINTS {
        let have = forward(&pth(name));
        assert_eq!(
            have.keys().collect::<Vec<_>>(),
            want.keys().collect::<Vec<_>>()
        );
        for (key, w) in &want {
            let h = &have[key];
            assert_eq!(h.dims(), w.dims(), "{name}: {key}");
            // Identical weights and inputs: the same computation, hence the same bits.
            assert!(
                bits(&h.to_dtype(DType::F32).unwrap()) == bits(&w.to_dtype(DType::F32).unwrap()),
                "{name}: output {key} differs"
            );
        }
    }
}

fn open_error(path: &Path) -> String {
    match WeightFile::open(path) {
        Ok(_) => panic!("{}: opened a broken checkpoint", path.display()),
        Err(e @ ModelError::WeightFile { .. }) => {
            let ModelError::WeightFile { path: p, .. } = &e else {
                unreachable!()
            };
            assert_eq!(p, path);
            let msg = e.to_string();
            assert!(msg.contains(&path.display().to_string()), "{msg}");
            msg
        }
        Err(e) => panic!("{}: wrong error kind: {e}", path.display()),
    }
}

#[test]
fn truncated_pth_gives_an_error_naming_the_file() {
    let bytes = std::fs::read(pth("pi3_tiny_model_key.pth")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let n = bytes.len();
    for keep in [0, 10, 1000, n / 2, n - 100, n - 1] {
        let path = dir.path().join(format!("truncated_{keep}.pth"));
        std::fs::write(&path, &bytes[..keep]).unwrap();
        let msg = open_error(&path);
        assert!(msg.contains("truncated or corrupt"), "{keep} bytes: {msg}");
        // The model loader reports the same typed error.
        let cfg =
            ModelConfig::from_preset_or_file(pi3_tiny().join("config.json").to_str().unwrap())
                .unwrap();
        assert!(matches!(
            load_network(&cfg, &path, &Device::Cpu),
            Err(ModelError::WeightFile { .. })
        ));
    }
}

#[test]
fn pth_without_a_state_dict_says_so() {
    let msg = open_error(&pth("no_state_dict.pth"));
    assert!(msg.contains("no tensors found"), "{msg}");
}

#[test]
fn pth_for_another_variant_names_the_missing_keys() {
    // Pi3 weights into the tiny GeoFF3D network: ConvHead, depth encoder and world-prior keys
    // are missing.
    let cfg = ModelConfig::from_preset_or_file(
        pi3_tiny()
            .join("../geoff3d_tiny/config.json")
            .to_str()
            .unwrap(),
    )
    .unwrap();
    let path = pth("pi3_tiny_bare.pth");
    match load_network(&cfg, &path, &Device::Cpu) {
        Err(ModelError::Weights {
            path: p,
            missing,
            mismatched: _,
        }) => {
            assert_eq!(p, path);
            assert!(
                missing.iter().any(|k| k.starts_with("depth_encoder.")),
                "{missing:?}"
            );
            assert!(
                missing.iter().any(|k| k.starts_with("point_head.")),
                "{missing:?}"
            );
        }
        Err(e) => panic!("wrong error: {e}"),
        Ok(_) => panic!("Pi3 weights loaded into GeoFF3D"),
    }
}
