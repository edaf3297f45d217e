//! Gradient checkpointing of transformer blocks (the reference trains with
//! `gradient_checkpointing`, strategy "all"): a checkpointed block keeps none of its
//! activations for the backward pass; the backward pass runs the block again, with the same
//! operations on the same input, and back-propagates through that copy. Activation memory
//! becomes every block's input plus one block's activations, for about one more forward pass
//! of arithmetic.
//!
//! candle's autograd has no recomputation hook, so a checkpointed block is an op of two
//! operands (its input and its detached output) whose backward pass does the recomputation.
//! The gradient of the input goes back into the graph; the gradients of the block's parameters,
//! which the outer graph never sees, go into a [`RecomputedGrads`] that the caller adds to the
//! graph's own ([`RecomputedGrads::take`]).

use crate::error::Result;
use candle_core::backend::{BackendDevice, BackendStorage};
use candle_core::{CpuStorage, CudaStorage, CustomOp2, Layout, Shape, Tensor, TensorId, Var};
use std::collections::{HashMap, HashSet};
use std::sync::{Arc, Mutex, MutexGuard};

/// A block as the recomputation calls it: its input to its output, parameters captured.
type BlockFn = dyn Fn(&Tensor) -> Result<Tensor> + Send + Sync;

/// The parameter gradients of checkpointed blocks, summed over every block (and every
/// micro-step) that produced one, until taken.
#[derive(Clone)]
pub struct RecomputedGrads {
    inner: Arc<Mutex<Collected>>,
}

struct Collected {
    /// Only these are kept: the recomputation's store also holds gradients of constants.
    wanted: HashSet<TensorId>,
    grads: HashMap<TensorId, Tensor>,
}

impl RecomputedGrads {
    /// Collects the gradients of `params` (the trainable variables) and of nothing else.
    pub fn for_params<'a>(params: impl IntoIterator<Item = &'a Tensor>) -> Self {
        Self {
            inner: Arc::new(Mutex::new(Collected {
                wanted: params.into_iter().map(Tensor::id).collect(),
                grads: HashMap::new(),
            })),
        }
    }

    /// The summed gradient of `param` collected so far, removed from the store.
    pub fn take(&self, param: &Tensor) -> Option<Tensor> {
        self.lock().grads.remove(&param.id())
    }

    fn lock(&self) -> MutexGuard<'_, Collected> {
        // A panic elsewhere cannot leave the maps half-updated: every update is one insert.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn absorb(&self, store: &candle_core::backprop::GradStore) -> candle_core::Result<()> {
        let mut collected = self.lock();
        let ids: Vec<TensorId> = store
            .get_ids()
            .filter(|id| collected.wanted.contains(id))
            .copied()
            .collect();
        for id in ids {
            let Some(grad) = store.get_id(id) else {
                continue;
            };
            let sum = match collected.grads.remove(&id) {
                Some(previous) => (previous + grad)?,
                None => grad.clone(),
            };
            collected.grads.insert(id, sum);
        }
        Ok(())
    }
}

/// `block(x)`, checkpointed into `recompute` when one is given and `x` needs a gradient.
/// (When `x` needs none there is no backward pass through the op to recompute in, so the
/// block runs as usual and its parameters get their gradients from the graph.)
pub fn run_block(
    recompute: Option<&RecomputedGrads>,
    x: &Tensor,
    block: impl Fn(&Tensor) -> Result<Tensor> + Send + Sync + 'static,
) -> Result<Tensor> {
    let Some(sink) = recompute.filter(|_| x.track_op()) else {
        return block(x);
    };
    // The forward pass runs with the parameters still tracked, so every layer takes the same
    // differentiable path as without checkpointing and gives the same values; the block's
    // graph is freed with the detached result.
    let output = block(&x.detach())?.detach();
    let op = Checkpointed {
        block: Box::new(block),
        sink: sink.clone(),
    };
    Ok(x.apply_op2(&output, op)?)
}

struct Checkpointed {
    block: Box<BlockFn>,
    sink: RecomputedGrads,
}

/// A contiguous copy of the values `l` selects from `s`, on `s`'s device.
fn copy_of<S>(s: &S, l: &Layout) -> candle_core::Result<S>
where
    S: BackendStorage,
    S::Device: BackendDevice<Storage = S>,
{
    let mut out = s.device().zeros_impl(l.shape(), s.dtype())?;
    s.copy_strided_src(&mut out, 0, l)?;
    Ok(out)
}

impl CustomOp2 for Checkpointed {
    fn name(&self) -> &'static str {
        "checkpointed-block"
    }

    /// The output is the second operand, computed before the op was applied.
    fn cpu_fwd(
        &self,
        _: &CpuStorage,
        _: &Layout,
        output: &CpuStorage,
        layout: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        Ok((copy_of(output, layout)?, layout.shape().clone()))
    }

    fn cuda_fwd(
        &self,
        _: &CudaStorage,
        _: &Layout,
        output: &CudaStorage,
        layout: &Layout,
    ) -> candle_core::Result<(CudaStorage, Shape)> {
        Ok((copy_of(output, layout)?, layout.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        _output: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let input = Var::from_tensor(&x.detach())?;
        let output = (self.block)(input.as_tensor()).map_err(candle_core::Error::wrap)?;
        // d(Σ output ⊙ grad)/d(output) is `grad` exactly, so this backward pass is the block's
        // share of the outer one.
        let mut store = (output * grad.detach())?.sum_all()?.backward()?;
        let dx = store.remove(input.as_tensor());
        self.sink.absorb(&store)?;
        Ok((dx, None))
    }
}
