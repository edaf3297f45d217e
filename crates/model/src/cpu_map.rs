//! Element-wise kernels of our own on CPU f32 tensors (GELU, bf16 rounding): the input is
//! copied once and the copy transformed in place, as one candle op without a backward pass.
//! Also the two checks every CPU op of this crate makes: an operand's f32 values, and the
//! thread setting of its `gemm` calls.

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};

struct InPlaceF32 {
    name: &'static str,
    transform: fn(&mut [f32]),
}

impl CustomOp1 for InPlaceF32 {
    fn name(&self) -> &'static str {
        self.name
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let mut out = contiguous_f32(s, l, self.name, "input")?.to_vec();
        (self.transform)(&mut out);
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }
}

/// `transform` applied to a copy of `t`'s values in logical order (f32 on the CPU). It has
/// no backward pass, so a tensor that needs a gradient is refused rather than cut off.
pub fn map_f32(
    t: &Tensor,
    name: &'static str,
    transform: fn(&mut [f32]),
) -> candle_core::Result<Tensor> {
    if t.track_op() {
        candle_core::bail!("{name}: no backward pass for a tensor that needs a gradient");
    }
    t.contiguous()?
        .apply_op1_no_bwd(&InPlaceF32 { name, transform })
}

/// The f32 values of a contiguous CPU operand, or an error naming the op and the operand.
pub fn contiguous_f32<'a>(
    s: &'a CpuStorage,
    l: &Layout,
    op: &str,
    what: &str,
) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        candle_core::bail!("{op}: {what} must be f32, got {:?}", s.dtype());
    };
    let Some((a, b)) = l.contiguous_offsets() else {
        candle_core::bail!("{op}: {what} must be contiguous");
    };
    Ok(&v[a..b])
}

/// `gemm`'s parallelism for candle's thread count, as candle's own matrix product sets it.
pub fn gemm_parallelism() -> gemm::Parallelism {
    let threads = candle_core::utils::get_num_threads();
    if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    }
}
