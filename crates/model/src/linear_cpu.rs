//! The CPU kernel of [`crate::layers::Linear`]: `x·Wᵀ + b` as one `gemm` that accumulates
//! onto rows pre-filled with the bias. candle's layer zero-fills its output, multiplies, then
//! adds the bias in a second pass over the output; in the networks' linear layers those two
//! passes were about 4% of a forward (`perf`).

use crate::cpu_map::{contiguous_f32, gemm_parallelism};
use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Shape};

/// `x·Wᵀ (+ b)` on the CPU: x (…, K) and weight (N, K) f32 and contiguous, bias (N); the output
/// is (…, N). Use [`LinearOp::Bias`] through `apply_op3` and [`LinearOp::NoBias`] through
/// `apply_op2`.
pub enum LinearOp {
    Bias,
    NoBias,
}

/// Products with at most this many rows (VGGT's camera trunk runs on one token per frame) read
/// the whole weight for little arithmetic: `gemm` runs them on one thread, at a fraction of the
/// memory's bandwidth.
const SKINNY_ROWS: usize = 16;

/// Output columns per task of a skinny product: a fixed split, so every element comes from the
/// same product whatever the thread count.
const SKINNY_COLUMNS: usize = 256;

/// `out (rows × n) (+)= x (rows × k) · wᵀ` with the weight's rows split into blocks of
/// [`SKINNY_COLUMNS`], one single-threaded `gemm` per block on rayon.
fn skinny(out: &mut [f32], x: &[f32], w: &[f32], [rows, n, k]: [usize; 3], accumulate: bool) {
    use rayon::prelude::*;
    let blocks = n.div_ceil(SKINNY_COLUMNS);
    let results: Vec<Vec<f32>> = (0..blocks)
        .into_par_iter()
        .map(|block| {
            let j0 = block * SKINNY_COLUMNS;
            let cols = SKINNY_COLUMNS.min(n - j0);
            let mut part = vec![0f32; rows * cols];
            for r in 0..rows {
                part[r * cols..(r + 1) * cols].copy_from_slice(&out[r * n + j0..r * n + j0 + cols]);
            }
            product_into(
                &mut part,
                cols,
                x,
                &w[j0 * k..(j0 + cols) * k],
                [rows, cols, k],
                accumulate,
                gemm::Parallelism::None,
            );
            part
        })
        .collect();
    for (block, part) in results.iter().enumerate() {
        let j0 = block * SKINNY_COLUMNS;
        let cols = part.len() / rows;
        for r in 0..rows {
            out[r * n + j0..r * n + j0 + cols].copy_from_slice(&part[r * cols..(r + 1) * cols]);
        }
    }
}

/// `out (rows × cols, row stride `stride`) (+)= x (rows × k) · wᵀ` for the weight rows `w`
/// (cols × k), all row-major; rows, cols and k at least 1.
fn product_into(
    out: &mut [f32],
    stride: usize,
    x: &[f32],
    w: &[f32],
    [rows, cols, k]: [usize; 3],
    accumulate: bool,
    parallelism: gemm::Parallelism,
) {
    assert!(rows > 0 && cols > 0 && k > 0 && stride >= cols);
    assert!(out.len() >= (rows - 1) * stride + cols && x.len() >= rows * k && w.len() >= cols * k);
    // SAFETY: the bounds just checked: dst element (r, j) at r·stride + j, lhs (r, kk) at
    // r·k + kk, and the rhs wᵀ has element (kk, j) at w[j·k + kk].
    unsafe {
        gemm::gemm(
            rows,
            cols,
            k,
            out.as_mut_ptr(),
            1,
            stride as isize,
            accumulate,
            x.as_ptr(),
            1,
            k as isize,
            w.as_ptr(),
            k as isize,
            1,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

fn product(
    (sx, lx): (&CpuStorage, &Layout),
    (sw, lw): (&CpuStorage, &Layout),
    bias: Option<&[f32]>,
) -> candle_core::Result<(CpuStorage, Shape)> {
    let x_dims = lx.shape().dims();
    let &[n, k] = lw.shape().dims() else {
        candle_core::bail!("linear: weight must be (out, in), got {:?}", lw.shape());
    };
    if x_dims.last() != Some(&k) || bias.is_some_and(|b| b.len() != n) {
        candle_core::bail!(
            "linear: input {:?} and weight {:?} (bias of {:?}) do not match",
            lx.shape(),
            lw.shape(),
            bias.map(<[f32]>::len)
        );
    }
    let x = contiguous_f32(sx, lx, "linear", "input")?;
    let w = contiguous_f32(sw, lw, "linear", "weight")?;
    let rows = x.len() / k.max(1);
    let mut out = match bias {
        Some(b) => b.repeat(rows),
        None => vec![0f32; rows * n],
    };
    if rows > 0 && rows <= SKINNY_ROWS && n > 0 && k > 0 {
        skinny(&mut out, x, w, [rows, n, k], bias.is_some());
    } else if rows > 0 && n > 0 && k > 0 {
        product_into(
            &mut out,
            n,
            x,
            w,
            [rows, n, k],
            bias.is_some(),
            gemm_parallelism(),
        );
    }
    let mut dims = x_dims.to_vec();
    if let Some(last) = dims.last_mut() {
        *last = n;
    }
    Ok((CpuStorage::F32(out), Shape::from(dims)))
}

impl CustomOp3 for LinearOp {
    fn name(&self) -> &'static str {
        "linear"
    }

    fn cpu_fwd(
        &self,
        sx: &CpuStorage,
        lx: &Layout,
        sw: &CpuStorage,
        lw: &Layout,
        sb: &CpuStorage,
        lb: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let bias = contiguous_f32(sb, lb, "linear", "bias")?;
        product((sx, lx), (sw, lw), Some(bias))
    }
}

impl CustomOp2 for LinearOp {
    fn name(&self) -> &'static str {
        "linear"
    }

    fn cpu_fwd(
        &self,
        sx: &CpuStorage,
        lx: &Layout,
        sw: &CpuStorage,
        lw: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        product((sx, lx), (sw, lw), None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Module, Tensor};

    #[test]
    fn equals_candles_linear_layer() {
        let values = |n: usize, seed: f32| {
            let v: Vec<f32> = (0..n)
                .map(|i| ((i as f32 * 0.618_034 + seed).fract() - 0.5) * 2.0)
                .collect();
            v
        };
        let dev = Device::Cpu;
        // 14 rows take the skinny path (with several column blocks), 21 rows one `gemm`.
        for (batch, n) in [(2, 5), (2, 600), (3, 5)] {
            let x = Tensor::from_vec(values(batch * 7 * 13, 0.1), (batch, 7, 13), &dev).unwrap();
            let w = Tensor::from_vec(values(n * 13, 0.4), (n, 13), &dev).unwrap();
            let b = Tensor::from_vec(values(n, 0.8), n, &dev).unwrap();
            check(&x, &w, b);
        }
    }

    fn check(x: &Tensor, w: &Tensor, b: Tensor) {
        for bias in [Some(b), None] {
            let want = candle_nn::Linear::new(w.clone(), bias.clone())
                .forward(x)
                .unwrap();
            let got = match &bias {
                Some(b) => x.apply_op3_no_bwd(w, b, &LinearOp::Bias).unwrap(),
                None => x.apply_op2_no_bwd(w, &LinearOp::NoBias).unwrap(),
            };
            assert_eq!(got.dims(), want.dims());
            let diff = crate::compare::max_abs(&(got - want).unwrap()).unwrap();
            assert!(diff < 1e-5, "bias {}: max |Δ| {diff}", bias.is_some());
        }
    }
}
