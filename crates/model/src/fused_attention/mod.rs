//! Fused scaled dot-product attention for the CPU: tiled over queries and keys with an online
//! softmax, so no more than one tile of scores (`QUERY_TILE × KEY_TILE` floats per task) ever
//! exists. Tasks are (batch·head, query tile) pairs run on rayon; inside a task the two
//! products of a tile (`Q·Kᵀ` and `P·V`) are single-threaded `gemm` calls and the softmax row
//! work is a vectorised kernel ([`exp`]). Each output row is computed by one task in a fixed
//! order, so results are identical for any thread count.

mod exp;

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp3, Layout, Shape};
use exp::RowKernels;
use rayon::prelude::*;

pub use exp::exp2_scalar;
pub use exp::RowKernels as SoftmaxKernels;

/// Query rows per task: enough rows to amortise packing each key tile, few enough that a
/// 30-view chunk gives thousands of tasks for the threads to share. (64–256 × 256–1024 were
/// timed on the 30-view global attention: on an AVX-512 Xeon 128 × 512 and 256 × 512 were
/// level; on an AVX2 EPYC 256 × 512 was the fastest in each of four alternating rounds,
/// 1.95–2.43 s against 2.22–2.80 s for 128 × 512.)
const QUERY_TILE: usize = 256;
/// Keys per tile: the score tile (256 × 512 f32, 512 KiB) and the key and value tiles.
const KEY_TILE: usize = 512;

/// `softmax(q·kᵀ·scale)·v` as a candle op on (B, H, L, D) f32 tensors whose last dimension is
/// contiguous; the output is a contiguous (B, H, Lq, D) tensor.
pub struct FusedAttention {
    pub scale: f32,
}

/// Where one (B, H, L, D) operand lies in its storage.
#[derive(Clone, Copy)]
struct Operand {
    start: usize,
    batch_stride: usize,
    head_stride: usize,
    row_stride: usize,
    rows: usize,
}

impl Operand {
    fn of(layout: &Layout, what: &str) -> candle_core::Result<(Self, [usize; 4])> {
        let dims = layout.shape().dims();
        let stride = layout.stride();
        if dims.len() != 4 {
            candle_core::bail!("fused attention: {what} must be (B, H, L, D), got {dims:?}");
        }
        if stride[3] != 1 && dims[3] > 1 {
            candle_core::bail!("fused attention: the last dimension of {what} must be contiguous");
        }
        Ok((
            Self {
                start: layout.start_offset(),
                batch_stride: stride[0],
                head_stride: stride[1],
                row_stride: stride[2],
                rows: dims[2],
            },
            [dims[0], dims[1], dims[2], dims[3]],
        ))
    }

    fn base(&self, b: usize, h: usize) -> usize {
        self.start + b * self.batch_stride + h * self.head_stride
    }
}

fn f32_slice<'a>(s: &'a CpuStorage, what: &str) -> candle_core::Result<&'a [f32]> {
    match s {
        CpuStorage::F32(v) => Ok(v),
        other => candle_core::bail!(
            "fused attention: {what} must be f32, got {:?}",
            other.dtype()
        ),
    }
}

impl CustomOp3 for FusedAttention {
    fn name(&self) -> &'static str {
        "fused-attention"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (q, qd) = Operand::of(l1, "q")?;
        let (k, kd) = Operand::of(l2, "k")?;
        let (v, vd) = Operand::of(l3, "v")?;
        let [b, h, lq, d] = qd;
        if kd[0] != b || kd[1] != h || kd[3] != d || vd[..3] != kd[..3] || vd[3] != d {
            candle_core::bail!("fused attention: q {qd:?}, k {kd:?}, v {vd:?} do not match");
        }
        if kd[2] == 0 {
            candle_core::bail!("fused attention: no keys to attend to");
        }
        let out = attend(
            Tensors {
                q: f32_slice(s1, "q")?,
                k: f32_slice(s2, "k")?,
                v: f32_slice(s3, "v")?,
                q_at: q,
                k_at: k,
                v_at: v,
            },
            (b, h, lq, d),
            self.scale,
        );
        Ok((CpuStorage::F32(out), Shape::from((b, h, lq, d))))
    }
}

struct Tensors<'a> {
    q: &'a [f32],
    k: &'a [f32],
    v: &'a [f32],
    q_at: Operand,
    k_at: Operand,
    v_at: Operand,
}

/// The whole attention: one contiguous (B, H, Lq, D) output.
fn attend(t: Tensors, (b, h, lq, d): (usize, usize, usize, usize), scale: f32) -> Vec<f32> {
    let mut out = vec![0f32; b * h * lq * d];
    if out.is_empty() {
        return out;
    }
    let kernels = RowKernels::detect();
    let lk = t.k_at.rows;
    out.par_chunks_mut(lq * d)
        .enumerate()
        .for_each(|(bh, head_out)| {
            let (bi, hi) = (bh / h, bh % h);
            let q0 = t.q_at.base(bi, hi);
            let k = &t.k[t.k_at.base(bi, hi)..];
            let v = &t.v[t.v_at.base(bi, hi)..];
            head_out
                .par_chunks_mut(QUERY_TILE * d)
                .enumerate()
                .for_each(|(tile, o)| {
                    let rows = o.len() / d;
                    let q = &t.q[q0 + tile * QUERY_TILE * t.q_at.row_stride..];
                    let tile = QueryTile {
                        q,
                        q_stride: t.q_at.row_stride,
                        k,
                        k_stride: t.k_at.row_stride,
                        v,
                        v_stride: t.v_at.row_stride,
                        rows,
                        keys: lk,
                        d,
                    };
                    tile.run(o, scale, kernels);
                });
        });
    out
}

/// One task: `rows` query rows against all keys of one head.
struct QueryTile<'a> {
    q: &'a [f32],
    q_stride: usize,
    k: &'a [f32],
    k_stride: usize,
    v: &'a [f32],
    v_stride: usize,
    rows: usize,
    keys: usize,
    d: usize,
}

impl QueryTile<'_> {
    fn run(&self, out: &mut [f32], scale: f32, kernels: RowKernels) {
        let (rows, d) = (self.rows, self.d);
        // Scores are compared and exponentiated in base 2: 2^((s − m)·scale·log2 e).
        let c = scale * std::f32::consts::LOG2_E;
        let tile_keys = KEY_TILE.min(self.keys).max(1);
        let mut scores = vec![0f32; rows * tile_keys];
        let mut run_max = vec![f32::NEG_INFINITY; rows];
        let mut run_sum = vec![0f32; rows];
        let mut start = 0;
        while start < self.keys {
            let n = tile_keys.min(self.keys - start);
            let s = &mut scores[..rows * n];
            // SAFETY: every pointer/stride pair addresses elements inside its slice: q rows
            // `0..rows` × `0..d`, k and v rows `start..start + n` × `0..d`, s `rows × n`.
            unsafe {
                gemm::gemm(
                    rows,
                    n,
                    d,
                    s.as_mut_ptr(),
                    1,
                    n as isize,
                    false,
                    self.q.as_ptr(),
                    1,
                    self.q_stride as isize,
                    self.k.as_ptr().add(start * self.k_stride),
                    self.k_stride as isize,
                    1,
                    0.0,
                    1.0,
                    false,
                    false,
                    false,
                    gemm::Parallelism::None,
                );
            }
            for (i, row) in s.chunks_exact_mut(n).enumerate() {
                let m_new = kernels.row_max(row).max(run_max[i]);
                let correction = if run_max[i] == f32::NEG_INFINITY {
                    0.0
                } else {
                    exp::exp2_scalar((run_max[i] - m_new) * c)
                };
                let sum = kernels.exp_sum(row, m_new, c);
                run_sum[i] = run_sum[i] * correction + sum;
                run_max[i] = m_new;
                if start > 0 && correction != 1.0 {
                    out[i * d..(i + 1) * d]
                        .iter_mut()
                        .for_each(|x| *x *= correction);
                }
            }
            // SAFETY: s is rows × n, v rows `start..start + n` × `0..d`, out rows × d.
            unsafe {
                gemm::gemm(
                    rows,
                    d,
                    n,
                    out.as_mut_ptr(),
                    1,
                    d as isize,
                    start > 0,
                    s.as_ptr(),
                    1,
                    n as isize,
                    self.v.as_ptr().add(start * self.v_stride),
                    1,
                    self.v_stride as isize,
                    1.0,
                    1.0,
                    false,
                    false,
                    false,
                    gemm::Parallelism::None,
                );
            }
            start += n;
        }
        for (row, &sum) in out.chunks_exact_mut(d).zip(&run_sum) {
            let inv = 1.0 / sum;
            row.iter_mut().for_each(|x| *x *= inv);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};

    /// Plain softmax attention in f64, the oracle.
    fn reference(
        q: &[f32],
        k: &[f32],
        v: &[f32],
        (bh, lq, lk, d): (usize, usize, usize, usize),
        scale: f64,
    ) -> Vec<f64> {
        let mut out = vec![0f64; bh * lq * d];
        for g in 0..bh {
            for i in 0..lq {
                let qi = &q[(g * lq + i) * d..][..d];
                let s: Vec<f64> = (0..lk)
                    .map(|j| {
                        let kj = &k[(g * lk + j) * d..][..d];
                        qi.iter()
                            .zip(kj)
                            .map(|(a, b)| *a as f64 * *b as f64)
                            .sum::<f64>()
                            * scale
                    })
                    .collect();
                let m = s.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                let e: Vec<f64> = s.iter().map(|x| (x - m).exp()).collect();
                let z: f64 = e.iter().sum();
                for (j, w) in e.iter().enumerate() {
                    let vj = &v[(g * lk + j) * d..][..d];
                    for c in 0..d {
                        out[(g * lq + i) * d + c] += w / z * vj[c] as f64;
                    }
                }
            }
        }
        out
    }

    fn values(len: usize, seed: u32, amp: f32) -> Vec<f32> {
        let mut x = seed.wrapping_mul(2_654_435_761).max(1);
        (0..len)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                (x as f32 / u32::MAX as f32 - 0.5) * amp
            })
            .collect()
    }

    /// `(port, oracle, max |scale·score|)`.
    fn run(
        b: usize,
        h: usize,
        lq: usize,
        lk: usize,
        d: usize,
        amp: f32,
    ) -> (Vec<f32>, Vec<f64>, f64) {
        let dev = Device::Cpu;
        let (qv, kv, vv) = (
            values(b * h * lq * d, 1, amp),
            values(b * h * lk * d, 2, amp),
            values(b * h * lk * d, 3, 1.0),
        );
        let q = Tensor::from_vec(qv.clone(), (b, h, lq, d), &dev).unwrap();
        let k = Tensor::from_vec(kv.clone(), (b, h, lk, d), &dev).unwrap();
        let v = Tensor::from_vec(vv.clone(), (b, h, lk, d), &dev).unwrap();
        let scale = 1.0 / (d as f64).sqrt();
        let got = q
            .apply_op3_no_bwd(
                &k,
                &v,
                &FusedAttention {
                    scale: scale as f32,
                },
            )
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let max_q = qv.iter().fold(0f32, |m, x| m.max(x.abs())) as f64;
        let max_k = kv.iter().fold(0f32, |m, x| m.max(x.abs())) as f64;
        let max_score = scale * d as f64 * max_q * max_k;
        (
            got,
            reference(&qv, &kv, &vv, (b * h, lq, lk, d), scale),
            max_score,
        )
    }

    #[test]
    fn matches_plain_softmax_across_tile_edges() {
        // Query and key counts off the tile sizes, several key tiles, peaked scores (amp 8).
        for &(b, h, lq, lk, d, amp) in &[
            (1, 1, 1, 1, 1, 1.0),
            (2, 3, 5, 7, 8, 1.0),
            (1, 2, 130, 1100, 64, 8.0),
            (1, 1, 64, 512, 32, 30.0),
        ] {
            let (got, want, max_score) = run(b, h, lq, lk, d, amp);
            let worst = got
                .iter()
                .zip(&want)
                .map(|(g, w)| (*g as f64 - w).abs())
                .fold(0f64, f64::max);
            // f32 scores carry a rounding error of about 2^-24·|score| each, and a softmax
            // weight moves by that much relative: the bound grows with the largest score.
            let bound = 2e-6 + 4.0 * f32::EPSILON as f64 * max_score;
            assert!(
                worst < bound,
                "({b},{h},{lq},{lk},{d}) amp {amp}: worst {worst:e} > {bound:e}"
            );
        }
    }

    #[test]
    fn strided_operands_equal_contiguous_ones() {
        let dev = Device::Cpu;
        // (B, L, H, D) storage viewed as (B, H, L, D): the layout the qkv projection produces.
        let x = Tensor::from_vec(values(2 * 70 * 4 * 16, 9, 4.0), (2, 70, 4, 16), &dev).unwrap();
        let strided = x.transpose(1, 2).unwrap();
        let contiguous = strided.contiguous().unwrap();
        let op = FusedAttention { scale: 0.25 };
        let a = strided.apply_op3_no_bwd(&strided, &strided, &op).unwrap();
        let b = contiguous
            .apply_op3_no_bwd(&contiguous, &contiguous, &op)
            .unwrap();
        let diff = (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert_eq!(diff, 0.0);
    }

    #[test]
    fn same_bytes_for_any_thread_count() {
        let dev = Device::Cpu;
        let t = |seed| {
            Tensor::from_vec(values(3 * 300 * 32, seed, 6.0), (1, 3, 300, 32), &dev).unwrap()
        };
        let (q, k, v) = (t(4), t(5), t(6));
        let op = FusedAttention { scale: 0.2 };
        let go = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| {
                    q.apply_op3_no_bwd(&k, &v, &op)
                        .unwrap()
                        .flatten_all()
                        .unwrap()
                        .to_vec1::<f32>()
                        .unwrap()
                })
        };
        let one = go(1);
        assert_eq!(one, go(2));
        assert_eq!(one, go(5));
    }
}
