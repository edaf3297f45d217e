//! Optional capture of named intermediates (the names of the parity fixtures), so stages can be
//! compared one by one and `weights run` can write them out.

use candle_core::Tensor;
use std::collections::BTreeMap;

#[derive(Default)]
pub struct Trace {
    enabled: bool,
    tensors: BTreeMap<String, Tensor>,
}

impl Trace {
    /// A trace that records.
    pub fn recording() -> Self {
        Self {
            enabled: true,
            tensors: BTreeMap::new(),
        }
    }

    /// A trace that records nothing (normal inference).
    pub fn off() -> Self {
        Self::default()
    }

    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// Record `make()` under `name` when recording; `make` is not run otherwise.
    pub fn put(
        &mut self,
        name: impl Into<String>,
        make: impl FnOnce() -> candle_core::Result<Tensor>,
    ) -> crate::Result<()> {
        if self.enabled {
            let t = make()?;
            self.tensors.insert(name.into(), t);
        }
        Ok(())
    }

    pub fn into_tensors(self) -> BTreeMap<String, Tensor> {
        self.tensors
    }
}
