//! The number format of the networks' matrix products (`--dtype f32|bf16|f16`).
//!
//! As PyTorch's autocast does, only the matrix products (linear layers, the convolutions run
//! as products) change format: their weights are stored in it and their inputs and outputs are
//! rounded to it, with f32 accumulation; normalisations, softmax, RoPE and the heads'
//! post-processing stay in f32. On CUDA the products run natively in the format. candle's CPU
//! matrix product has no bf16 kernel, so on the CPU the weights keep the format's values in
//! f32 and the activations are rounded to the format before an f32 product: the same numbers a
//! bf16 GEMM with f32 accumulation gives, at f32's memory and somewhat slower than f32 (the
//! rounding passes; see docs/model.md).

use crate::error::{ModelError, Result};
use candle_core::{DType, Device, Tensor};
use std::fmt;
use std::str::FromStr;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    #[default]
    F32,
    Bf16,
    F16,
}

impl Precision {
    /// The reference's choice: f32 on the CPU, bf16 autocast on CUDA.
    pub fn default_for(device: &Device) -> Self {
        if device.is_cuda() {
            Self::Bf16
        } else {
            Self::F32
        }
    }

    pub fn dtype(self) -> DType {
        match self {
            Self::F32 => DType::F32,
            Self::Bf16 => DType::BF16,
            Self::F16 => DType::F16,
        }
    }

    /// Bits of the significand (with the implicit one): 24, 8, 11. The relative rounding
    /// error of one value is at most 2^-bits.
    pub fn significand_bits(self) -> u32 {
        match self {
            Self::F32 => 24,
            Self::Bf16 => 8,
            Self::F16 => 11,
        }
    }

    /// A weight as stored for this format: on CUDA in the format itself; on the CPU as f32
    /// holding the format's values. candle's CPU product is f32 only, and widening stored bf16
    /// weights at every call made a bf16 forward 1.6–2× as slow as f32.
    pub fn store(self, w: Tensor) -> candle_core::Result<Tensor> {
        if self == Self::F32 {
            return Ok(w);
        }
        if w.device().is_cpu() {
            self.round_on_cpu(&w)
        } else {
            w.to_dtype(self.dtype())
        }
    }

    /// f32 values rounded to this format, kept in f32 (the CPU's stand-in for the format; an
    /// activation entering or a result leaving a product of this format).
    pub(crate) fn round_on_cpu(self, t: &Tensor) -> candle_core::Result<Tensor> {
        match self {
            Self::F32 => Ok(t.clone()),
            // A tensor in a training graph goes through candle's conversions (the same values):
            // their gradient passes through, rounded to the format, as through autocast's casts.
            Self::Bf16 if t.track_op() => t.to_dtype(DType::BF16)?.to_dtype(DType::F32),
            Self::Bf16 => crate::bf16_round::round_to_bf16(t),
            Self::F16 => t.to_dtype(DType::F16)?.to_dtype(DType::F32),
        }
    }

    /// `product(x)` on the CPU as a product of this format: `x` (an f32 activation) rounded
    /// to the format before, the result after (no rounding in f32). For the crate's own CPU
    /// products, whose weights are stored by [`Self::store`].
    pub(crate) fn cpu_product(
        self,
        x: &Tensor,
        product: impl FnOnce(&Tensor) -> candle_core::Result<Tensor>,
    ) -> candle_core::Result<Tensor> {
        let x = self.round_on_cpu(&x.contiguous()?)?;
        self.round_on_cpu(&product(&x)?)
    }

    /// `a · b` where the operand on side `weight` is a stored weight (see [`Self::store`]) and
    /// the other an f32 activation; the result is f32, rounded to the format as the product's
    /// output is.
    pub fn matmul(self, a: &Tensor, b: &Tensor, weight: WeightSide) -> candle_core::Result<Tensor> {
        if self == Self::F32 {
            return a.matmul(b);
        }
        if a.device().is_cpu() {
            // The stored weight already holds the format's values; only the activation and
            // the result are rounded.
            let round = |t: &Tensor| self.round_on_cpu(t);
            let product = match weight {
                WeightSide::Left => a.matmul(&round(b)?)?,
                WeightSide::Right => round(a)?.matmul(b)?,
            };
            return round(&product);
        }
        let dt = self.dtype();
        a.to_dtype(dt)?
            .matmul(&b.to_dtype(dt)?)?
            .to_dtype(DType::F32)
    }
}

/// Which operand of [`Precision::matmul`] is the stored weight.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightSide {
    Left,
    Right,
}

impl fmt::Display for Precision {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::F32 => "f32",
            Self::Bf16 => "bf16",
            Self::F16 => "f16",
        })
    }
}

impl FromStr for Precision {
    type Err = ModelError;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "f32" | "float32" | "fp32" => Ok(Self::F32),
            "bf16" | "bfloat16" => Ok(Self::Bf16),
            "f16" | "float16" | "fp16" | "half" => Ok(Self::F16),
            _ => Err(ModelError::Input {
                name: "dtype".into(),
                reason: format!("'{s}' is not a supported dtype (f32, bf16, f16)"),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_prints_the_three_formats() {
        for p in [Precision::F32, Precision::Bf16, Precision::F16] {
            assert_eq!(p.to_string().parse::<Precision>().unwrap(), p);
        }
        assert_eq!("BF16".parse::<Precision>().unwrap(), Precision::Bf16);
        let err = "int8".parse::<Precision>().unwrap_err().to_string();
        assert!(err.contains("int8") && err.contains("bf16"), "{err}");
        assert_eq!(Precision::default_for(&Device::Cpu), Precision::F32);
    }

    #[test]
    fn low_precision_products_round_like_the_format() {
        let dev = Device::Cpu;
        // 1 + 2^-9 is an f16 (11-bit significand) but not a bf16 (8 bits): it rounds to 1.
        let x = 1.0f32 + 1.0 / 512.0;
        let a = Tensor::new(&[[x, 0.0]], &dev).unwrap();
        let w = Tensor::new(&[[1.0f32], [1.0]], &dev).unwrap();
        let product = |p: Precision| {
            let y = p
                .matmul(&a, &p.store(w.clone()).unwrap(), WeightSide::Right)
                .unwrap();
            assert_eq!(y.dtype(), DType::F32);
            y.to_vec2::<f32>().unwrap()[0][0]
        };
        assert_eq!(product(Precision::F32), x);
        assert_eq!(product(Precision::F16), x);
        assert_eq!(product(Precision::Bf16), 1.0);
    }
}
