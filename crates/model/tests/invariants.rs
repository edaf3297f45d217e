//! Invariants of SPEC-MODEL: permutation equivariance across views (Pi3), orthonormal
//! rotations with det +1, RoPE identity at position (0, 0).

mod common;

use common::*;

use candle_core::{Device, IndexOp, Tensor};
use geoff3d_model::heads::rotation_from_raw;
use geoff3d_model::rope::{Positions, Rope2d};
use geoff3d_model::runner::load_network;
use geoff3d_model::{Inputs, ModelConfig, Trace};

#[test]
fn pi3_is_permutation_equivariant_across_views() {
    let dir = fixture("pi3_tiny");
    let cfg = ModelConfig::from_preset_or_file(dir.join("config.json").to_str().unwrap()).unwrap();
    let (net, _) = load_network(&cfg, &dir.join("weights.safetensors"), &Device::Cpu).unwrap();
    let named =
        candle_core::safetensors::load(dir.join("inputs.safetensors"), &Device::Cpu).unwrap();
    let imgs = named["imgs"].clone();
    let perm = [2u32, 0, 1];
    let idx = Tensor::new(&perm, &Device::Cpu).unwrap();
    let permuted = imgs.index_select(&idx, 1).unwrap();
    let a = net
        .forward(&Inputs::images_only(imgs), &mut Trace::off())
        .unwrap();
    let b = net
        .forward(&Inputs::images_only(permuted), &mut Trace::off())
        .unwrap();
    for key in ["local_points", "conf"] {
        let want = a[key].index_select(&idx, 1).unwrap();
        let err = max_abs(&(&b[key] - &want).unwrap());
        assert!(err <= 1e-4 * max_abs(&want), "{key}: {err}");
    }
    // Camera poses live in a frame shared by all views: relative poses are equivariant.
    let rel = |poses: &Tensor, i: usize, j: usize| -> Vec<f32> {
        let pi = poses.i((0, i)).unwrap().to_vec2::<f32>().unwrap();
        let pj = poses.i((0, j)).unwrap().to_vec2::<f32>().unwrap();
        let mi = nalgebra::Matrix4::from_fn(|r, c| pi[r][c] as f64);
        let mj = nalgebra::Matrix4::from_fn(|r, c| pj[r][c] as f64);
        let m = mi.try_inverse().unwrap() * mj;
        m.iter().map(|&v| v as f32).collect()
    };
    let (pa, pb) = (&a["camera_poses"], &b["camera_poses"]);
    // View perm[k] of the original is view k of the permuted chunk.
    let ra = rel(pa, perm[0] as usize, perm[1] as usize);
    let rb = rel(pb, 0, 1);
    for (x, y) in ra.iter().zip(&rb) {
        assert!((x - y).abs() < 1e-4, "{ra:?} vs {rb:?}");
    }
}

#[test]
fn rotations_are_orthonormal_with_det_plus_one() {
    let raws: [[f32; 9]; 3] = [
        [0.3, -1.2, 0.5, 2.0, 0.1, -0.7, 0.05, 0.9, 1.4],
        [-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0], // det −1 input: must still give +1
        [1.0, 1e-3, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
    ];
    for raw in raws {
        let r = rotation_from_raw(&raw).unwrap();
        assert!((r.transpose() * r - nalgebra::Matrix3::identity()).norm() < 1e-9);
        assert!((r.determinant() - 1.0).abs() < 1e-9);
    }
}

#[test]
fn rope_is_identity_at_the_origin() {
    let x = Tensor::arange(0f32, 2.0 * 3.0 * 32.0, &Device::Cpu)
        .unwrap()
        .reshape((1, 2, 3, 32))
        .unwrap();
    let x = (x * 0.01).unwrap().sin().unwrap();
    let pos = Positions {
        rows: vec![0.0; 3],
        cols: vec![0.0; 3],
    };
    let rope = Rope2d::new(100.0, 32, &pos, &Device::Cpu).unwrap();
    let y = rope.apply(&x).unwrap();
    assert_eq!(max_abs(&(y - &x).unwrap()), 0.0);
    // And not the identity elsewhere.
    let pos = Positions {
        rows: vec![1.0, 2.0, 3.0],
        cols: vec![0.0; 3],
    };
    let y = Rope2d::new(100.0, 32, &pos, &Device::Cpu)
        .unwrap()
        .apply(&x)
        .unwrap();
    assert!(max_abs(&(y - &x).unwrap()) > 1e-3);
}
