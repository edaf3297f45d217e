//! Forward time and peak RSS of the cases of the reference timings
//! (`shared/fixtures/model/TIMINGS.md`): full-size Pi3 / Pi3X with synthetic weights on
//! 224×224 views, and the tiny parity fixtures. Run one case per process so the peak RSS
//! belongs to that case:
//!
//! ```text
//! cargo run --release -p geoff3d-model --example bench_model -- pi3_n2
//! ```
//!
//! Cases: pi3_n2 pi3_n4 pi3_n8 pi3x_n2 pi3x_n4 pi3x_n4_priors pi3_tiny pi3x_tiny geoff3d_tiny,
//! and VGGT's vggt_n2 vggt_n4 vggt_n8 vggt_tiny (images only, all heads but tracking).
//! A full-size case takes `--weights FILE` to load a checkpoint instead of synthetic weights
//! (`scripts/bench_model_vs_torch.sh` gives both runtimes the same file).
//!
//! Two more cases feed the projection of a full 30-view 518×392 chunk (no reference timing):
//! * `pi3_n2_392x518`: a full-size case at another image size (`<variant>_n<N>[_priors][_HxW]`,
//!   default 224×224; here H = 392, W = 518);
//! * `attn_global_30x518x392`: one global decoder attention of that chunk (16 heads of 64,
//!   30·(37·28 + 5) = 31,230 keys) on a sample of 2,048 query rows, extrapolated to all rows.
//!
//! Options: `--device cpu|cuda` (a build with the `cuda` feature), `--dtype f32|bf16|f16`
//! [default: the device's, as `reconstruct`], `--runs N` timed runs after the warm-up
//! [default: 5 for the tiny cases, 3 otherwise]. `geoff3d_n<N>_priors` adds GeoFF3D's world
//! translation and rotation priors to Pi3X's.
//!
//! `gemm_<M>x<K>x<N>` times one linear layer (M tokens, K → N features, weights stored
//! (N, K) as in the checkpoints) as the networks run it, for the machine comparison with
//! `scripts/gemm_peer.py` (the same products in numpy's BLAS).

use candle_core::{Device, Tensor};
use geoff3d_model::attention::attention;
use geoff3d_model::family::{load_any, AnyConfig, AnyNetwork};
use geoff3d_model::params::{Params, SyntheticParams};
use geoff3d_model::runner::read_inputs;
use geoff3d_model::vggt::Vggt;
use geoff3d_model::{Inputs, Network, Precision};
use std::path::PathBuf;
use std::time::Instant;

fn peak_rss_gib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
        .map(|kb| kb / (1024.0 * 1024.0))
        .unwrap_or(f64::NAN)
}

/// Deterministic pseudo-random values in [0, 1].
fn uniform(len: usize) -> Vec<f32> {
    (0..len)
        .map(|i| ((i as f32 * 0.618_034).fract() + (i as f32 * 0.000_37).sin().abs()) * 0.5)
        .collect()
}

/// Deterministic pseudo-random images in [0, 1].
fn images(n: usize, (hh, ww): (usize, usize), dev: &Device) -> Tensor {
    Tensor::from_vec(uniform(n * 3 * hh * ww), (1, n, 3, hh, ww), dev).expect("image tensor")
}

/// The value after `flag` on the command line.
fn option(args: &[String], flag: &str) -> Option<String> {
    args.iter().position(|a| a == flag).map(|i| {
        args.get(i + 1)
            .cloned()
            .unwrap_or_else(|| panic!("{flag} VALUE"))
    })
}

/// The N sizes of a case name's `AxBx…` part (`form` names them in the panic message).
fn case_dims<const N: usize>(dims: &str, form: &str) -> [usize; N] {
    let d: Vec<usize> = dims.split('x').map(|v| v.parse().expect(form)).collect();
    d.try_into().unwrap_or_else(|_| panic!("{form}"))
}

/// Median seconds of `runs` calls after one warm-up.
fn median_secs(runs: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut times: Vec<f64> = (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(|a, b| a.total_cmp(b));
    times[runs / 2]
}

/// One global decoder attention of a 30-view 518×392 chunk on a sample of query rows: the
/// fused kernel, the former query-chunked matmul + softmax, and this machine's f32 GEMM
/// throughput on a product of the same size class, all in this one process.
fn global_attention_case() {
    use geoff3d_model::attention::chunked;
    let (heads, hd) = (16, 64);
    let keys = 30 * (37 * 28 + 5);
    let rows = 2048;
    let t = |len: usize, scale: f32| {
        let v: Vec<f32> = uniform(heads * len * hd)
            .iter()
            .map(|x| (x - 0.5) * scale)
            .collect();
        Tensor::from_vec(v, (1, heads, len, hd), &Device::Cpu).expect("tensor")
    };
    let (q, k, v) = (t(rows, 2.0), t(keys, 2.0), t(keys, 1.0));
    let scale = 1.0 / (hd as f64).sqrt();
    let fused = median_secs(3, || {
        attention(&q, &k, &v, scale).expect("attention");
    });
    let q_few = q.narrow(2, 0, 512).expect("rows");
    let old = median_secs(1, || {
        chunked(&q_few, &k, &v, scale).expect("attention");
    }) * (rows as f64 / 512.0);
    let (m, kk, n) = (2048, 1024, 4096);
    let a = Tensor::from_vec(uniform(m * kk), (m, kk), &Device::Cpu).expect("a");
    let b = Tensor::from_vec(uniform(kk * n), (kk, n), &Device::Cpu).expect("b");
    let gemm = median_secs(5, || {
        a.matmul(&b).expect("matmul");
    });
    let gemm_rate = 2.0 * (m * kk * n) as f64 / gemm / 1e9;
    let flop = 4.0 * (rows * keys * hd * heads) as f64;
    let rate = flop / fused / 1e9;
    let full = fused * keys as f64 / rows as f64;
    println!(
        "| attn_global_30x518x392 | {rows} of {keys} query rows | fused {fused:.3} s, {rate:.1} GFLOP/s | query-chunked {old:.3} s, {:.1} GFLOP/s | GEMM {m}x{kk}x{n} {gemm_rate:.1} GFLOP/s | fused / GEMM {:.0}% | one full layer {full:.1} s | 18 global layers {:.1} min | peak RSS {:.2} GiB |",
        flop / old / 1e9,
        100.0 * rate / gemm_rate,
        18.0 * full / 60.0,
        peak_rss_gib()
    );
}

/// One linear layer, (M, K) · (N, K)ᵀ, median of 7 runs after a warm-up.
fn linear_case(m: usize, k: usize, n: usize) {
    use candle_core::Module;
    let x = Tensor::from_vec(uniform(m * k), (1, m, k), &Device::Cpu).expect("x");
    let w = Tensor::from_vec(uniform(n * k), (n, k), &Device::Cpu).expect("w");
    let layer = candle_nn::Linear::new(w, None);
    let median = median_secs(7, || {
        layer.forward(&x).expect("linear");
    });
    println!(
        "| gemm_{m}x{k}x{n} | median {:.2} ms | {:.1} GFLOP/s |",
        median * 1e3,
        2.0 * (m * k * n) as f64 / median / 1e9
    );
}

/// One 3×3 convolution with replicate padding as the conv heads run it (B views of C × H × W
/// to C_out channels), for the comparison with `scripts/conv3x3_peer.py`: the op as the
/// networks run it, named by its kernel, and where that is the direct kernel the three `gemm`
/// products too, in the same run.
fn conv3x3_case([b, c, h, w]: [usize; 4], cout: usize) {
    use geoff3d_model::conv3x3_cpu::{self, Conv3x3Cpu, Padding};
    let (xs, ws, bs) = (uniform(b * c * h * w), uniform(cout * 9 * c), uniform(cout));
    let x = Tensor::from_vec(xs.clone(), (b, c, h, w), &Device::Cpu).expect("x");
    let weight = Tensor::from_vec(ws.clone(), (cout, 9 * c), &Device::Cpu).expect("weight");
    let bias = Tensor::from_vec(bs.clone(), cout, &Device::Cpu).expect("bias");
    let row = |kernel: &str, median: f64| {
        println!(
            "| conv3x3_{b}x{c}x{h}x{w}x{cout} ({kernel}) | median {:.2} ms | {:.1} GFLOP/s |",
            median * 1e3,
            2.0 * (b * cout * 9 * c * h * w) as f64 / median / 1e9
        );
    };
    let kernel = conv3x3_cpu::kernel_name();
    row(
        kernel,
        median_secs(7, || {
            x.apply_op3_no_bwd(&weight, &bias, &Conv3x3Cpu(Padding::Replicate))
                .expect("conv3x3");
        }),
    );
    if kernel != "products" {
        row(
            "products",
            median_secs(7, || {
                conv3x3_cpu::convolve_by_products(
                    &xs,
                    &ws,
                    &bs,
                    [b, c, h, w],
                    cout,
                    Padding::Replicate,
                );
            }),
        );
    }
}

/// The priors of the reference priors row: f = 0.9·W at the centre, 5° rotations, 0.5-unit
/// steps along x, depths in [2, 3], all masks on; with `world`, GeoFF3D's world translation and
/// rotation priors of the same cameras too.
fn with_priors(
    mut inp: Inputs,
    n: usize,
    (hh, ww): (usize, usize),
    world: bool,
    dev: &Device,
) -> Inputs {
    let f = 0.9 * ww as f32;
    let (cx, cy) = (ww as f32 / 2.0, hh as f32 / 2.0);
    let k: Vec<f32> = (0..n)
        .flat_map(|_| [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0])
        .collect();
    let mut poses = Vec::new();
    for i in 0..n {
        let a = (5.0f32 * i as f32).to_radians();
        poses.extend([
            a.cos(),
            0.0,
            a.sin(),
            0.5 * i as f32,
            0.0,
            1.0,
            0.0,
            0.0,
            -a.sin(),
            0.0,
            a.cos(),
            0.0,
            0.0,
            0.0,
            0.0,
            1.0,
        ]);
    }
    let depths: Vec<f32> = (0..n * hh * ww)
        .map(|i| 2.0 + (i as f32 * 0.377_19).fract())
        .collect();
    if world {
        let centres: Vec<f32> = (0..n)
            .flat_map(|i| [poses[16 * i + 3], poses[16 * i + 7], poses[16 * i + 11]])
            .collect();
        let rotations: Vec<f32> = (0..n)
            .flat_map(|i| (0..3).flat_map(move |r| (0..3).map(move |c| (i, r, c))))
            .map(|(i, r, c)| poses[16 * i + 4 * r + c])
            .collect();
        inp.world_translations = Some(Tensor::from_vec(centres, (1, n, 3), dev).expect("t"));
        inp.world_rotations = Some(Tensor::from_vec(rotations, (1, n, 3, 3), dev).expect("R"));
        inp.mask_world_translation = Some(vec![true; n]);
        inp.mask_world_rotation = Some(vec![true; n]);
    }
    inp.intrinsics = Some(Tensor::from_vec(k, (1, n, 3, 3), dev).expect("K"));
    inp.poses_c2w = Some(Tensor::from_vec(poses, (1, n, 4, 4), dev).expect("poses"));
    inp.depths = Some(Tensor::from_vec(depths, (1, n, hh, ww), dev).expect("depths"));
    inp.mask_depth = Some(vec![true; n]);
    inp.mask_ray = Some(vec![true; n]);
    inp.mask_pose = Some(vec![true; n]);
    inp
}

fn main() {
    geoff3d_core::allocator::keep_freed_memory();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let case = args.first().cloned().unwrap_or_else(|| "pi3_tiny".into());
    let weights = option(&args, "--weights").map(PathBuf::from);
    let dev = geoff3d_model::device::device_from_name(
        &option(&args, "--device").unwrap_or_else(|| "cpu".into()),
    )
    .expect("device");
    let precision: Precision = option(&args, "--dtype")
        .map(|d| d.parse().expect("dtype"))
        .unwrap_or_else(|| Precision::default_for(&dev));
    let runs_flag: Option<usize> = option(&args, "--runs").map(|r| r.parse().expect("runs"));
    if case == "attn_global_30x518x392" {
        global_attention_case();
        return;
    }
    if let Some(dims) = case.strip_prefix("gemm_") {
        let [m, k, n] = case_dims(dims, "gemm_MxKxN");
        linear_case(m, k, n);
        return;
    }
    if let Some(dims) = case.strip_prefix("conv3x3_") {
        let [b, c, h, w, cout] = case_dims(dims, "conv3x3_BxCxHxWxCOUT");
        conv3x3_case([b, c, h, w], cout);
        return;
    }
    let t0 = Instant::now();
    let (net, inputs, runs): (AnyNetwork, Inputs, usize) = if case.ends_with("_tiny") {
        // VGGT's fixture is the repository's own; the Pi3 family's are shared.
        let root = if case.starts_with("vggt") {
            concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures")
        } else {
            concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../../shared/fixtures/model"
            )
        };
        let dir = PathBuf::from(root).join(&case);
        let cfg = AnyConfig::from_preset_or_file(dir.join("config.json").to_str().expect("path"))
            .expect("config");
        let (net, _) =
            load_any(&cfg, &dir.join("weights.safetensors"), &dev, precision).expect("weights");
        (
            net,
            read_inputs(&dir.join("inputs.safetensors"), &dev).expect("inputs"),
            runs_flag.unwrap_or(5),
        )
    } else {
        let (variant, rest) = case.split_once("_n").expect("case like pi3_n2");
        let mut parts = rest.split('_');
        let n: usize = parts
            .next()
            .and_then(|s| s.parse().ok())
            .expect("view count");
        let (mut priors, mut size) = (false, (224, 224));
        for part in parts {
            match part.split_once('x') {
                _ if part == "priors" => priors = true,
                Some((h, w)) => size = (h.parse().expect("height"), w.parse().expect("width")),
                None => panic!("unknown case suffix '{part}'"),
            }
        }
        let cfg = AnyConfig::preset(variant).expect("preset");
        let net = match &weights {
            // A real checkpoint file, as users run the released weights.
            Some(file) => load_any(&cfg, file, &dev, precision).expect("weights").0,
            None => {
                let mut src = SyntheticParams {
                    device: dev.clone(),
                };
                let mut p = Params::with_precision(&mut src, precision);
                match &cfg {
                    AnyConfig::Pi3(c) => {
                        AnyNetwork::Pi3(Network::load(c, &mut p, &dev).expect("build"))
                    }
                    AnyConfig::Vggt(c) => {
                        AnyNetwork::Vggt(Vggt::load(c, &mut p, &dev).expect("build"))
                    }
                }
            }
        };
        let mut inputs = Inputs::images_only(images(n, size, &dev));
        if priors {
            inputs = with_priors(inputs, n, size, variant == "geoff3d", &dev);
        }
        (net, inputs, runs_flag.unwrap_or(3))
    };
    let construct = t0.elapsed().as_secs_f64();
    // A GPU runs kernels asynchronously: each timing ends when the device is done.
    let forward = || {
        let t = Instant::now();
        net.forward(&inputs).expect("forward");
        dev.synchronize().expect("synchronize");
        t.elapsed().as_secs_f64()
    };
    let warm = forward();
    let times: Vec<f64> = (0..runs.max(1)).map(|_| forward()).collect();
    let mut sorted = times.clone();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let median = sorted[sorted.len() / 2];
    let runs: Vec<String> = times.iter().map(|t| format!("{t:.4}")).collect();
    println!(
        "| {case} | {} {precision} | construct {construct:.3} s | warm-up {warm:.4} s | median {median:.4} s ({}) | peak RSS {:.2} GiB |",
        if dev.is_cuda() { "cuda" } else { "cpu" },
        runs.join(", "),
        peak_rss_gib()
    );
}
