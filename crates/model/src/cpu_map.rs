//! Element-wise kernels of our own on CPU f32 tensors (GELU, bf16 rounding): the input is
//! copied once and the copy transformed in place, as one candle op without a backward pass.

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
        let CpuStorage::F32(v) = s else {
            candle_core::bail!("{}: f32 only, got {:?}", self.name, s.dtype());
        };
        let Some((a, b)) = l.contiguous_offsets() else {
            candle_core::bail!("{}: contiguous input only", self.name);
        };
        let mut out = v[a..b].to_vec();
        (self.transform)(&mut out);
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }
}

/// `transform` applied to a copy of `t`'s values in logical order (f32 on the CPU).
pub fn map_f32(
    t: &Tensor,
    name: &'static str,
    transform: fn(&mut [f32]),
) -> candle_core::Result<Tensor> {
    t.contiguous()?
        .apply_op1_no_bwd(&InPlaceF32 { name, transform })
}
