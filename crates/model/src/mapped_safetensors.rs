//! A memory-mapped `.safetensors` checkpoint whose pages are handed back to the kernel as each
//! tensor is copied out, so the weights are resident once (as the network's tensors) rather
//! than twice (the mapped file and the converted copies) while a model is built.

use candle_core::safetensors::Load;
use candle_core::{DType, Device, Tensor};
use safetensors::tensor::{Metadata, TensorView};
use std::collections::HashMap;
use std::path::Path;

/// Bytes of the little-endian header length that opens every safetensors file.
const HEADER_LEN_BYTES: usize = 8;

struct Slot {
    dtype: safetensors::Dtype,
    shape: Vec<usize>,
    /// Byte range of the data in the file.
    start: usize,
    end: usize,
}

pub struct MappedSafetensors {
    map: memmap2::Mmap,
    slots: HashMap<String, Slot>,
}

impl MappedSafetensors {
    /// Maps and validates the file (header, offsets, sizes). Errors are plain reasons; the
    /// caller names the file.
    ///
    /// # Safety
    /// The file must not be truncated or rewritten while mapped, the condition of every
    /// memory-mapped checkpoint reader.
    pub unsafe fn open(path: &Path) -> Result<Self, String> {
        let file = std::fs::File::open(path).map_err(|e| e.to_string())?;
        // SAFETY: forwarded to the caller (see above); the map is read-only.
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| e.to_string())?;
        let (header, metadata): (usize, Metadata) =
            safetensors::SafeTensors::read_metadata(&map)
                .map_err(|e| format!("not a safetensors file: {e}"))?;
        let data_at = HEADER_LEN_BYTES + header;
        let slots = metadata
            .tensors()
            .into_iter()
            .map(|(name, info)| {
                let (a, b) = info.data_offsets;
                let slot = Slot {
                    dtype: info.dtype,
                    shape: info.shape.clone(),
                    start: data_at + a,
                    end: data_at + b,
                };
                (name, slot)
            })
            .collect();
        Ok(Self { map, slots })
    }

    /// Name, shape and dtype of every tensor (in no particular order).
    pub fn entries(&self) -> impl Iterator<Item = (&str, &[usize], safetensors::Dtype)> {
        self.slots
            .iter()
            .map(|(n, s)| (n.as_str(), s.shape.as_slice(), s.dtype))
    }

    /// Copies one tensor out (converted to `dtype`, on the CPU), then releases its pages.
    pub fn load(&self, name: &str, dtype: DType) -> Result<Tensor, String> {
        let slot = self.slots.get(name).ok_or("not in file")?;
        let bytes = &self.map[slot.start..slot.end];
        let view =
            TensorView::new(slot.dtype, slot.shape.clone(), bytes).map_err(|e| e.to_string())?;
        let tensor = view
            .load(&Device::Cpu)
            .and_then(|t| t.to_dtype(dtype))
            .map_err(|e| e.to_string())?;
        self.release(slot.start, slot.end - slot.start);
        Ok(tensor)
    }

    /// Drops the mapped pages of a byte range from this process's memory; a later read faults
    /// them in again from the file, so this is an optimisation, never a loss of data.
    #[cfg(unix)]
    fn release(&self, offset: usize, len: usize) {
        // SAFETY: the map is a read-only mapping of a file: after MADV_DONTNEED the next access
        // reads the same bytes back from the file, and no reference into the range outlives
        // `load`'s copy.
        let _ = unsafe {
            self.map
                .unchecked_advise_range(memmap2::UncheckedAdvice::DontNeed, offset, len)
        };
    }

    #[cfg(not(unix))]
    fn release(&self, _offset: usize, _len: usize) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loads_every_dtype_and_refuses_what_is_not_there() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.safetensors");
        let a = Tensor::arange(0f32, 12.0, &Device::Cpu)
            .unwrap()
            .reshape((3, 4))
            .unwrap();
        let b = a.to_dtype(DType::BF16).unwrap();
        let tensors: HashMap<String, Tensor> =
            [("a".to_string(), a.clone()), ("b".to_string(), b)].into();
        candle_core::safetensors::save(&tensors, &path).unwrap();
        // SAFETY: the test owns the file.
        let st = unsafe { MappedSafetensors::open(&path) }.unwrap();
        assert_eq!(st.entries().count(), 2);
        for name in ["a", "b", "a"] {
            let got = st.load(name, DType::F32).unwrap();
            assert_eq!(got.dims(), &[3, 4]);
            let diff = (got - &a).unwrap().abs().unwrap().sum_all().unwrap();
            assert_eq!(diff.to_scalar::<f32>().unwrap(), 0.0, "{name}");
        }
        assert_eq!(st.load("a", DType::F16).unwrap().dtype(), DType::F16);
        assert!(st
            .load("c", DType::F32)
            .unwrap_err()
            .contains("not in file"));
        std::fs::write(&path, b"\x04\x00\x00\x00\x00\x00\x00\x00{}").unwrap();
        // SAFETY: as above.
        let err = unsafe { MappedSafetensors::open(&path) }.err().unwrap();
        assert!(err.contains("not a safetensors file"), "{err}");
    }
}
