//! The CPU kernel of [`crate::layers::Conv3x3`]: a 3×3 convolution with replicate padding (the
//! conv heads of Pi3X and GeoFF3D) or zero padding (VGGT's DPT heads) as three accumulating
//! matrix products over shifted views of the padded input, with no im2col. On x86-64 with AVX2
//! and FMA but no AVX-512 the op runs [`crate::conv3x3_direct`] instead, a direct kernel that
//! copies nothing but the padding.
//!
//! One view's input is padded and turned channels-last, (H + 2, W + 2, C), in a reused buffer,
//! and its output is computed on the padded width: H rows of W + 2 columns, the last two of
//! each row discarded at the end. On that grid the kernel row ky reads, for output column j, the
//! 3·C consecutive floats at `(j + ky·(W + 2))·C`: the three taps of the row and all channels,
//! so each kernel row is one `gemm` with K = 3·C of the weight, ordered (ky, kx, c), with a
//! strided view of the buffer. The output starts as the bias and accumulates the three
//! products. The column matrix the first version built (nine copies of the input, assembled
//! by candle's `cat` and strided copies) cost as much time as the products in Pi3X's conv
//! heads, and nine products with K = C over a channels-first buffer ran 1.04–1.7× slower than
//! these three (`perf`; a standalone timing of the four head shapes). Each output element comes
//! from the same products in the same order whatever the thread count (`gemm` splits rows and
//! columns, never the sum).

use crate::cpu_map::{contiguous_f32, gemm_parallelism};
use candle_core::{CpuStorage, CustomOp3, Layout, Shape};
use rayon::prelude::*;

/// How the input is extended by one pixel on every side.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Padding {
    /// Edge pixels repeated (PyTorch `padding_mode='replicate'`).
    Replicate,
    /// Zeros (PyTorch's default `padding=1`).
    Zeros,
}

impl Padding {
    /// The input index that index `p` of a side padded by one (0..=n + 1, for a side of n)
    /// repeats, or `None` where the padded side holds a zero.
    pub fn source(self, p: usize, n: usize) -> Option<usize> {
        match self {
            Self::Zeros if p == 0 || p == n + 1 => None,
            _ => Some(p.saturating_sub(1).min(n - 1)),
        }
    }
}

/// `conv3x3(x, weight) + bias` with padding of one, as a candle op on the CPU:
/// x (B, C, H, W), weight (C_out, 9·C) in (ky, kx, c) order (see [`weight_taps_first`]), bias
/// (C_out, 1) or (C_out); all f32 and contiguous. Output (B, C_out, H, W).
pub struct Conv3x3Cpu(pub Padding);

/// A PyTorch conv weight (C_out, C, 3, 3) as the (C_out, 9·C) matrix of this kernel.
pub fn weight_taps_first(w: &candle_core::Tensor) -> candle_core::Result<candle_core::Tensor> {
    let (cout, c, _, _) = w.dims4()?;
    w.permute((0, 2, 3, 1))?
        .contiguous()?
        .reshape((cout, 9 * c))
}

impl CustomOp3 for Conv3x3Cpu {
    fn name(&self) -> &'static str {
        match self.0 {
            Padding::Replicate => "conv3x3-replicate",
            Padding::Zeros => "conv3x3-zeros",
        }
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
        let &[b, c, h, w] = l1.shape().dims() else {
            candle_core::bail!("conv3x3: input must be (B, C, H, W), got {:?}", l1.shape());
        };
        let &[cout, taps] = l2.shape().dims() else {
            candle_core::bail!("conv3x3: weight must be (C_out, C·9), got {:?}", l2.shape());
        };
        if taps != c * 9 || l3.shape().elem_count() != cout {
            candle_core::bail!(
                "conv3x3: input {:?}, weight {:?} and bias {:?} do not match",
                l1.shape(),
                l2.shape(),
                l3.shape()
            );
        }
        if h == 0 || w == 0 || c == 0 || cout == 0 {
            candle_core::bail!(
                "conv3x3: empty input {:?} or weight {:?}",
                l1.shape(),
                l2.shape()
            );
        }
        let x = contiguous_f32(s1, l1, "conv3x3", "input")?;
        let weight = contiguous_f32(s2, l2, "conv3x3", "weight")?;
        let bias = contiguous_f32(s3, l3, "conv3x3", "bias")?;
        let dims = [b, c, h, w];
        #[cfg(target_arch = "x86_64")]
        if crate::conv3x3_direct::preferred() {
            if let Some(out) = crate::conv3x3_direct::convolve(x, weight, bias, dims, cout, self.0)
            {
                return Ok((CpuStorage::F32(out), Shape::from((b, cout, h, w))));
            }
        }
        let out = convolve_by_products(x, weight, bias, dims, cout, self.0);
        Ok((CpuStorage::F32(out), Shape::from((b, cout, h, w))))
    }
}

/// Which kernel [`Conv3x3Cpu`] runs on this CPU: `"direct"` ([`crate::conv3x3_direct`]) or
/// `"products"` (three `gemm` products, [`convolve_by_products`]).
pub fn kernel_name() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    if crate::conv3x3_direct::preferred() {
        return "direct";
    }
    "products"
}

/// The convolution as three accumulating `gemm` products (what [`Conv3x3Cpu`] runs where the
/// direct kernel is not preferred; public so that the model benchmark can time both): x
/// (B, C, H, W), weight (C_out, 9·C) in (ky, kx, c) order, bias (C_out); output (B, C_out, H, W).
pub fn convolve_by_products(
    x: &[f32],
    weight: &[f32],
    bias: &[f32],
    dims: [usize; 4],
    cout: usize,
    padding: Padding,
) -> Vec<f32> {
    let [b, c, h, w] = dims;
    let pw = w + 2;
    let cols = h * pw;
    // Two pixels to spare: the last kernel row of the last output row reads two past the
    // padded grid (into the discarded columns only).
    let mut padded = vec![0f32; ((h + 2) * pw + 2) * c];
    let mut grid = vec![0f32; cout * cols];
    let mut out = vec![0f32; b * cout * h * w];
    let parallelism = gemm_parallelism();
    for (view, out_view) in x
        .chunks_exact(c * h * w)
        .zip(out.chunks_exact_mut(cout * h * w))
    {
        pad_channels_last(view, &mut padded[..(h + 2) * pw * c], [c, h, w], padding);
        for (row, &bv) in grid.chunks_exact_mut(cols).zip(bias) {
            row.fill(bv);
        }
        for ky in 0..3 {
            // SAFETY: dst is cout × cols; lhs element (o, r) is weight[o·9c + ky·3c + r] with
            // r < 3c, inside (cout, 9c); rhs element (r, j) is padded[(j + ky·pw)·c + r] with
            // j < h·pw, at most (h·pw + 2·pw + 2)·c − 1, inside the buffer of
            // ((h + 2)·pw + 2)·c.
            unsafe {
                gemm::gemm(
                    cout,
                    cols,
                    3 * c,
                    grid.as_mut_ptr(),
                    1,
                    cols as isize,
                    true,
                    weight.as_ptr().add(ky * 3 * c),
                    1,
                    (9 * c) as isize,
                    padded.as_ptr().add(ky * pw * c),
                    c as isize,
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
        for (o_plane, g_rows) in out_view
            .chunks_exact_mut(h * w)
            .zip(grid.chunks_exact(cols))
        {
            for (o_row, g_row) in o_plane.chunks_exact_mut(w).zip(g_rows.chunks_exact(pw)) {
                o_row.copy_from_slice(&g_row[..w]);
            }
        }
    }
    out
}

/// One view (C, H, W) into `padded` (H + 2, W + 2, C), its border by `padding`.
fn pad_channels_last(view: &[f32], padded: &mut [f32], [c, h, w]: [usize; 3], padding: Padding) {
    let pw = w + 2;
    padded
        .par_chunks_exact_mut(pw * c)
        .enumerate()
        .for_each(|(py, dst_row)| {
            let Some(y) = padding.source(py, h) else {
                dst_row.fill(0.0);
                return;
            };
            for ci in 0..c {
                let src_row = &view[(ci * h + y) * w..(ci * h + y + 1) * w];
                for (px, dst) in dst_row.chunks_exact_mut(c).enumerate() {
                    dst[ci] = padding.source(px, w).map_or(0.0, |x| src_row[x]);
                }
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The convolution written out term by term, in f64.
    fn direct(
        x: &[f32],
        weight: &[f32],
        bias: &[f32],
        dims: [usize; 4],
        cout: usize,
        padding: Padding,
    ) -> Vec<f64> {
        let [b, c, h, w] = dims;
        let at = |v: usize, ci: usize, y: isize, xx: isize| {
            let outside = y < 0 || xx < 0 || y >= h as isize || xx >= w as isize;
            if padding == Padding::Zeros && outside {
                return 0.0;
            }
            let y = y.clamp(0, h as isize - 1) as usize;
            let xx = xx.clamp(0, w as isize - 1) as usize;
            x[((v * c + ci) * h + y) * w + xx] as f64
        };
        let mut out = Vec::with_capacity(b * cout * h * w);
        for v in 0..b {
            for o in 0..cout {
                for y in 0..h {
                    for xx in 0..w {
                        let mut s = bias[o] as f64;
                        for ci in 0..c {
                            for ky in 0..3 {
                                for kx in 0..3 {
                                    s += weight[o * c * 9 + ci * 9 + ky * 3 + kx] as f64
                                        * at(
                                            v,
                                            ci,
                                            y as isize + ky as isize - 1,
                                            xx as isize + kx as isize - 1,
                                        );
                                }
                            }
                        }
                        out.push(s);
                    }
                }
            }
        }
        out
    }

    fn values(n: usize, seed: f32) -> Vec<f32> {
        (0..n)
            .map(|i| ((i as f32 * 0.618_034 + seed).fract() - 0.5) * 2.0)
            .collect()
    }

    /// Odd shapes for both kernels: one pixel, one row or column, widths on both sides of the
    /// direct kernel's 16-pixel tile, output channel counts that leave every block size, input
    /// channels over its 32-channel block (partial sums kept in the output).
    const SHAPES: [([usize; 4], usize); 9] = [
        ([2, 3, 5, 7], 4),
        ([1, 1, 1, 1], 1),
        ([3, 5, 1, 6], 2),
        ([1, 2, 9, 1], 3),
        ([1, 4, 3, 16], 13),
        ([2, 3, 4, 17], 7),
        ([1, 40, 3, 33], 11),
        ([1, 70, 2, 9], 32),
        ([2, 6, 6, 31], 6),
    ];

    /// A kernel under test: (x, weight, bias, dims, C_out, padding) → output.
    type Kernel = fn(&[f32], &[f32], &[f32], [usize; 4], usize, Padding) -> Vec<f32>;

    /// `kernel` against the f64 sum on every shape and both paddings.
    fn check_against_direct_sum(kernel: Kernel, what: &str) {
        for (dims, cout) in SHAPES {
            for padding in [Padding::Replicate, Padding::Zeros] {
                let [b, c, h, w] = dims;
                let x = values(b * c * h * w, 0.1);
                let weight = values(cout * c * 9, 0.3);
                let bias = values(cout, 0.7);
                let w4 = candle_core::Tensor::from_vec(
                    weight.clone(),
                    (cout, c, 3, 3),
                    &candle_core::Device::Cpu,
                )
                .unwrap();
                let taps_first: Vec<f32> = weight_taps_first(&w4)
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1()
                    .unwrap();
                let got = kernel(&x, &taps_first, &bias, dims, cout, padding);
                let want = direct(&x, &weight, &bias, dims, cout, padding);
                assert_eq!(got.len(), want.len());
                for (i, (g, e)) in got.iter().zip(&want).enumerate() {
                    let tol = 1e-6 * (1.0 + (9 * c) as f64).sqrt() * (1.0 + e.abs());
                    assert!(
                        (*g as f64 - e).abs() <= tol,
                        "{what} {dims:?} → {cout} ({padding:?}): element {i}: {g} vs {e}"
                    );
                }
            }
        }
    }

    #[test]
    fn products_equal_the_direct_sum_on_odd_shapes() {
        check_against_direct_sum(convolve_by_products, "products");
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn direct_kernel_equals_the_direct_sum_on_odd_shapes() {
        if !crate::conv3x3_direct::supported() {
            eprintln!("no AVX2 and FMA on this CPU: the direct kernel is not used here");
            return;
        }
        check_against_direct_sum(
            |x, w, b, dims, cout, p| {
                crate::conv3x3_direct::convolve(x, w, b, dims, cout, p).unwrap()
            },
            "direct kernel",
        );
    }

    /// The same bits with one thread as with four (tiles are split over threads, never sums).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn direct_kernel_does_not_depend_on_the_thread_count() {
        if !crate::conv3x3_direct::supported() {
            return;
        }
        let (dims, cout) = ([2, 70, 11, 37], 17);
        let [b, c, h, w] = dims;
        let x = values(b * c * h * w, 0.2);
        let weight = values(cout * c * 9, 0.4);
        let bias = values(cout, 0.9);
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| {
                    crate::conv3x3_direct::convolve(&x, &weight, &bias, dims, cout, Padding::Zeros)
                        .unwrap()
                })
        };
        let one: Vec<u32> = run(1).iter().map(|v| v.to_bits()).collect();
        let four: Vec<u32> = run(4).iter().map(|v| v.to_bits()).collect();
        assert_eq!(one, four);
    }
}
