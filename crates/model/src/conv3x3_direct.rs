//! A direct 3×3 convolution for x86-64 CPUs with AVX2 and FMA: what
//! [`crate::conv3x3_cpu::Conv3x3Cpu`] runs where it is faster than three `gemm` products.
//!
//! Beyond their multiply-adds the products cost packing: `gemm` copies the shifted input into
//! panels for every product, and with few output channels (VGGT's last head convolution has
//! 32) each packed value feeds only 2·C_out multiply-adds. Here nothing of the input is copied
//! but the padding: a view is padded channels-first, (C, H + 2, W + 2), and a tile of 16 output
//! pixels of one row × up to 6 output channels is accumulated in twelve registers, reading 16
//! consecutive floats of a padded row per tap (the tap's offset is `ky·(W + 2) + kx`) and
//! broadcasting the channels' weights, which are packed once per call in the order the loop
//! reads them. The taps of 32 input channels at a time go over all tiles of a few rows, so
//! those weights (6.75 KiB per block of output channels) stay in the first-level cache; the
//! partial sums wait in the output. On VGGT's head shapes this ran 1.2–2.2× as fast as the
//! products (`bench_model conv3x3_…`, docs/benchmarks-model.md). Each output element is one task's fixed sequence of
//! multiply-adds, so the result does not depend on the thread count.

use crate::conv3x3_cpu::Padding;
use rayon::prelude::*;
use std::arch::x86_64::{
    __m256, _mm256_broadcast_ss, _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_set1_ps,
    _mm256_storeu_ps, _mm_prefetch, _MM_HINT_T0,
};
use std::ops::Range;

/// Most output channels of one tile (the broadcast operand).
const CHANNELS: usize = 6;
/// Floats of one AVX register; a tile is two of them wide.
const LANES: usize = 8;
const TILE: usize = 2 * LANES;
/// Input channels whose taps one pass over a stripe of rows reads: their packed weights for
/// one block of output channels are 6.75 KiB and stay in the first-level cache.
const CHANNEL_BLOCK: usize = 32;
/// Tiles of one task at least (several rows where rows are short), so that a channel block's
/// packed weights serve many tiles once they are in the cache.
const TILES_PER_TASK: usize = 32;

/// Whether the CPU can run the kernel (AVX2 and FMA).
pub fn supported() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

/// Whether [`crate::conv3x3_cpu::Conv3x3Cpu`] uses the kernel: where it is supported and the
/// CPU has no AVX-512, for which `gemm` has 512-bit kernels and this one has none.
pub fn preferred() -> bool {
    static PREFERRED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *PREFERRED.get_or_init(|| supported() && !std::arch::is_x86_feature_detected!("avx512f"))
}

/// The convolution of [`crate::conv3x3_cpu::Conv3x3Cpu`] (same operands; the same result up to
/// rounding): x (B, C, H, W), weight (C_out, 9·C) in (ky, kx, c) order, bias (C_out), output
/// (B, C_out, H, W). `None` where the CPU does not support it.
pub fn convolve(
    x: &[f32],
    weight: &[f32],
    bias: &[f32],
    dims: [usize; 4],
    cout: usize,
    padding: Padding,
) -> Option<Vec<f32>> {
    if !supported() {
        return None;
    }
    let [b, c, h, w] = dims;
    let grid = Grid::new(h, w);
    let blocks = OutputBlocks::new(cout);
    let packed = pack_weights(weight, c, &blocks);
    let mut padded = vec![0f32; c * grid.plane];
    let mut out = vec![0f32; b * cout * h * w];
    let stripe = TILES_PER_TASK.div_ceil(w.div_ceil(TILE));
    let stripes = h.div_ceil(stripe);
    for (view, out_view) in x
        .chunks_exact(c * h * w)
        .zip(out.chunks_exact_mut(cout * h * w))
    {
        pad_channels_first(view, &mut padded, [c, h, w], &grid, padding);
        let out_base = SharedOut(out_view.as_mut_ptr());
        (0..stripes * blocks.count)
            .into_par_iter()
            .for_each(|task| {
                let (stripe_index, block) = (task / blocks.count, task % blocks.count);
                let task = Task {
                    padded: &padded,
                    packed: &packed,
                    bias,
                    out: &out_base,
                    grid: &grid,
                    blocks: &blocks,
                    channels: c,
                    plane_out: h * w,
                };
                let rows = stripe_index * stripe..((stripe_index + 1) * stripe).min(h);
                // SAFETY: this task alone writes rows `rows` of its block's output channels,
                // inside (cout, h, w): tasks differ in their stripe or their block.
                unsafe { task.run(rows, block) };
            });
    }
    Some(out)
}

/// What every task of one view reads, and the output it writes into.
struct Task<'a> {
    padded: &'a [f32],
    packed: &'a [f32],
    bias: &'a [f32],
    out: &'a SharedOut,
    grid: &'a Grid,
    blocks: &'a OutputBlocks,
    channels: usize,
    /// H·W.
    plane_out: usize,
}

impl Task<'_> {
    /// Rows `rows` of output block `block`: per block of input channels, tile by tile.
    ///
    /// # Safety
    /// No other task writes these rows of this block's channels at the same time.
    unsafe fn run(&self, rows: Range<usize>, block: usize) {
        let (c, grid) = (self.channels, self.grid);
        let panel_len = c * 9 * CHANNELS;
        let panel = &self.packed[block * panel_len..(block + 1) * panel_len];
        let outputs = self.blocks.range(block);
        let bias = &self.bias[outputs.clone()];
        for c0 in (0..c).step_by(CHANNEL_BLOCK) {
            let channels = c0..(c0 + CHANNEL_BLOCK).min(c);
            for y in rows.clone() {
                for x0 in (0..grid.width).step_by(TILE) {
                    // The reads stay inside `padded` and the panel (`Grid`, `pack_weights`),
                    // the writes inside the output (the rows and channels the caller gave).
                    let tile = Tile {
                        input: self.padded.as_ptr().add(y * grid.padded_width + x0),
                        out: self
                            .out
                            .0
                            .add(outputs.start * self.plane_out + y * grid.width + x0),
                        channel_stride: self.plane_out,
                        valid: (grid.width - x0).min(TILE),
                    };
                    tile_dispatch(&tile, grid, panel, bias, channels.clone());
                }
            }
        }
    }
}

/// The output's base pointer shared by the tasks (each writes its own rows and channels).
struct SharedOut(*mut f32);
// SAFETY: the tasks write disjoint elements (see `convolve`).
unsafe impl Sync for SharedOut {}

/// The output channels split into blocks of at most [`CHANNELS`], as even as they go (32 is
/// 6 + 6 + 5 + 5 + 5 + 5 rather than five sixes and a two, whose tile is all loads).
struct OutputBlocks {
    count: usize,
    base: usize,
    /// Blocks with one channel more than `base`, the first ones.
    larger: usize,
}

impl OutputBlocks {
    fn new(cout: usize) -> Self {
        let count = cout.div_ceil(CHANNELS);
        Self {
            count,
            base: cout / count,
            larger: cout % count,
        }
    }

    fn range(&self, block: usize) -> Range<usize> {
        let start = block * self.base + block.min(self.larger);
        start..start + self.base + usize::from(block < self.larger)
    }
}

/// The padded channels-first view: planes of (H + 2)·(W + 2) floats and a tail of zeros, so
/// that a tile that starts inside a row may read past the row's end (its extra lanes are
/// discarded).
struct Grid {
    width: usize,
    /// W + 2.
    padded_width: usize,
    /// Floats of one channel's plane, tail included.
    plane: usize,
    /// The nine taps' offsets from a tile's first pixel, in (ky, kx) order.
    taps: [usize; 9],
}

impl Grid {
    fn new(h: usize, w: usize) -> Self {
        let pw = w + 2;
        let mut taps = [0; 9];
        for (t, tap) in taps.iter_mut().enumerate() {
            *tap = (t / 3) * pw + t % 3;
        }
        // The last tile of the last row starts at x ≤ W − 1 and reads TILE floats from taps up
        // to 2·pw + 2 further: up to (H − 1)·pw + W − 1 + 2·pw + 2 + TILE − 1 < (H + 2)·pw + TILE.
        Self {
            width: w,
            padded_width: pw,
            plane: (h + 2) * pw + TILE,
            taps,
        }
    }
}

/// Weights (C_out, 9·C) in (ky, kx, c) order as, per output block, (c, tap, [`CHANNELS`]): the
/// order the tile loop broadcasts them. Lanes past a block's channels are zeros.
fn pack_weights(weight: &[f32], c: usize, blocks: &OutputBlocks) -> Vec<f32> {
    let mut packed = vec![0f32; blocks.count * c * 9 * CHANNELS];
    for (block, panel) in packed.chunks_exact_mut(c * 9 * CHANNELS).enumerate() {
        for (lane, o) in blocks.range(block).enumerate() {
            for tap in 0..9 {
                for ci in 0..c {
                    panel[(ci * 9 + tap) * CHANNELS + lane] = weight[(o * 9 + tap) * c + ci];
                }
            }
        }
    }
    packed
}

/// One view (C, H, W) into `padded` (C, H + 2, W + 2), its border by `padding`.
fn pad_channels_first(
    view: &[f32],
    padded: &mut [f32],
    [_, h, w]: [usize; 3],
    grid: &Grid,
    padding: Padding,
) {
    let pw = grid.padded_width;
    padded
        .par_chunks_exact_mut(grid.plane)
        .zip(view.par_chunks_exact(h * w))
        .for_each(|(plane, src)| {
            for py in 0..h + 2 {
                let dst = &mut plane[py * pw..(py + 1) * pw];
                let Some(y) = padding.source(py, h) else {
                    dst.fill(0.0);
                    continue;
                };
                let row = &src[y * w..][..w];
                dst[1..=w].copy_from_slice(row);
                let edge = |px| padding.source(px, w).map_or(0.0, |x| row[x]);
                (dst[0], dst[w + 1]) = (edge(0), edge(w + 1));
            }
        });
}

/// [`tile_taps`] for the block's channel count.
///
/// # Safety
/// As [`tile_taps`].
#[target_feature(enable = "avx2,fma")]
unsafe fn tile_dispatch(
    tile: &Tile,
    grid: &Grid,
    panel: &[f32],
    bias: &[f32],
    channels: Range<usize>,
) {
    match bias.len() {
        6 => tile_taps::<6>(tile, grid, panel, bias, channels),
        5 => tile_taps::<5>(tile, grid, panel, bias, channels),
        4 => tile_taps::<4>(tile, grid, panel, bias, channels),
        3 => tile_taps::<3>(tile, grid, panel, bias, channels),
        2 => tile_taps::<2>(tile, grid, panel, bias, channels),
        _ => tile_taps::<1>(tile, grid, panel, bias, channels),
    }
}

/// Where one tile reads and writes.
struct Tile {
    /// The tile's first pixel in the padded view's first channel.
    input: *const f32,
    /// The tile's first pixel in the first of its output channels.
    out: *mut f32,
    channel_stride: usize,
    /// Pixels of the tile inside the row (the rest are computed and discarded).
    valid: usize,
}

/// 16 pixels × N output channels over the taps of `channels`, added to the partial sums in the
/// output (to the bias for the first channel block), stored as the tile's valid pixels.
///
/// # Safety
/// The tile's reads (all taps of its 16 pixels in `channels`) lie inside the padded view, its
/// writes (`valid` pixels of N channels) inside the output; `panel` is the block's weights.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn tile_taps<const N: usize>(
    tile: &Tile,
    grid: &Grid,
    panel: &[f32],
    bias: &[f32],
    channels: Range<usize>,
) {
    let mut acc = [[_mm256_set1_ps(0.0); 2]; N];
    for (o, a) in acc.iter_mut().enumerate() {
        *a = if channels.start == 0 {
            [_mm256_set1_ps(bias[o]); 2]
        } else {
            let mut lanes = [0f32; TILE];
            std::ptr::copy_nonoverlapping(
                tile.out.add(o * tile.channel_stride),
                lanes.as_mut_ptr(),
                tile.valid,
            );
            load_pair(&lanes)
        };
    }
    let taps = grid.taps;
    let mut w = panel.as_ptr().add(channels.start * 9 * CHANNELS);
    for ci in channels {
        let plane = tile.input.add(ci * grid.plane);
        // The next channel's three rows of the tile: the planes lie a whole map apart, which
        // the hardware's prefetchers do not follow (1.0–1.3× faster on the heads' shapes,
        // medians of three runs). A prefetch never faults, so the address may pass the last
        // plane.
        let next = plane.wrapping_add(grid.plane);
        for ky in 0..3 {
            let row = next.wrapping_add(ky * grid.padded_width) as *const i8;
            _mm_prefetch::<_MM_HINT_T0>(row);
            _mm_prefetch::<_MM_HINT_T0>(row.wrapping_add(64));
        }
        for &tap in &taps {
            if N == CHANNELS {
                // SAFETY: N is 6, so `acc` is six pairs.
                let six = &mut *(acc.as_mut_ptr() as *mut [[__m256; 2]; CHANNELS]);
                tap_six(six, plane.add(tap), w);
            } else {
                let lo = _mm256_loadu_ps(plane.add(tap));
                let hi = _mm256_loadu_ps(plane.add(tap + LANES));
                for (o, a) in acc.iter_mut().enumerate() {
                    let wv = _mm256_broadcast_ss(&*w.add(o));
                    a[0] = _mm256_fmadd_ps(wv, lo, a[0]);
                    a[1] = _mm256_fmadd_ps(wv, hi, a[1]);
                }
            }
            w = w.add(CHANNELS);
        }
    }
    for (o, a) in acc.iter().enumerate() {
        let dst = tile.out.add(o * tile.channel_stride);
        if tile.valid == TILE {
            _mm256_storeu_ps(dst, a[0]);
            _mm256_storeu_ps(dst.add(LANES), a[1]);
        } else {
            let mut lanes = [0f32; TILE];
            _mm256_storeu_ps(lanes.as_mut_ptr(), a[0]);
            _mm256_storeu_ps(lanes.as_mut_ptr().add(LANES), a[1]);
            std::ptr::copy_nonoverlapping(lanes.as_ptr(), dst, tile.valid);
        }
    }
}

/// One tap of a full tile: 16 input floats at `input`, six weights at `w`, twelve
/// multiply-adds. Written out because the compiler, left to schedule the nine taps, hoisted the
/// next tap's loads and sent one of the twelve accumulators through the stack every tap
/// (the kernel ran 1.2–1.7× slower); here the accumulators, the two inputs and the broadcast
/// weight are fifteen of the sixteen registers.
///
/// # Safety
/// `input` may be read for 16 floats, `w` for 6.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn tap_six(acc: &mut [[__m256; 2]; CHANNELS], input: *const f32, w: *const f32) {
    let [[a0, a1], [a2, a3], [a4, a5], [a6, a7], [a8, a9], [a10, a11]] = acc;
    std::arch::asm!(
        "vmovups {lo}, [{x}]",
        "vmovups {hi}, [{x} + 32]",
        "vbroadcastss {b}, dword ptr [{w}]",
        "vfmadd231ps {a0}, {b}, {lo}",
        "vfmadd231ps {a1}, {b}, {hi}",
        "vbroadcastss {b}, dword ptr [{w} + 4]",
        "vfmadd231ps {a2}, {b}, {lo}",
        "vfmadd231ps {a3}, {b}, {hi}",
        "vbroadcastss {b}, dword ptr [{w} + 8]",
        "vfmadd231ps {a4}, {b}, {lo}",
        "vfmadd231ps {a5}, {b}, {hi}",
        "vbroadcastss {b}, dword ptr [{w} + 12]",
        "vfmadd231ps {a6}, {b}, {lo}",
        "vfmadd231ps {a7}, {b}, {hi}",
        "vbroadcastss {b}, dword ptr [{w} + 16]",
        "vfmadd231ps {a8}, {b}, {lo}",
        "vfmadd231ps {a9}, {b}, {hi}",
        "vbroadcastss {b}, dword ptr [{w} + 20]",
        "vfmadd231ps {a10}, {b}, {lo}",
        "vfmadd231ps {a11}, {b}, {hi}",
        x = in(reg) input,
        w = in(reg) w,
        lo = out(ymm_reg) _,
        hi = out(ymm_reg) _,
        b = out(ymm_reg) _,
        a0 = inout(ymm_reg) *a0,
        a1 = inout(ymm_reg) *a1,
        a2 = inout(ymm_reg) *a2,
        a3 = inout(ymm_reg) *a3,
        a4 = inout(ymm_reg) *a4,
        a5 = inout(ymm_reg) *a5,
        a6 = inout(ymm_reg) *a6,
        a7 = inout(ymm_reg) *a7,
        a8 = inout(ymm_reg) *a8,
        a9 = inout(ymm_reg) *a9,
        a10 = inout(ymm_reg) *a10,
        a11 = inout(ymm_reg) *a11,
        options(nostack, readonly, preserves_flags),
    );
}

#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn load_pair(lanes: &[f32; TILE]) -> [__m256; 2] {
    [
        _mm256_loadu_ps(lanes.as_ptr()),
        _mm256_loadu_ps(lanes.as_ptr().add(LANES)),
    ]
}

#[cfg(test)]
mod tests {
    use super::OutputBlocks;

    #[test]
    fn output_blocks_cover_the_channels_evenly() {
        for cout in 1..=40 {
            let blocks = OutputBlocks::new(cout);
            let mut next = 0;
            for b in 0..blocks.count {
                let r = blocks.range(b);
                assert_eq!(r.start, next, "cout {cout}");
                assert!(
                    (1..=super::CHANNELS).contains(&r.len()),
                    "cout {cout}: {r:?}"
                );
                next = r.end;
            }
            assert_eq!(next, cout);
        }
        let sizes: Vec<usize> = (0..6)
            .map(|b| OutputBlocks::new(32).range(b).len())
            .collect();
        assert_eq!(sizes, [6, 6, 5, 5, 5, 5]);
    }
}
