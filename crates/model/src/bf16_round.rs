//! f32 values rounded to the nearest bf16 and kept in f32, in one pass (the CPU path of
//! `--dtype bf16`). Converting to candle's bf16 tensor and back costs two passes and a second
//! allocation per product, which made bf16 forwards markedly slower than f32 on the CPU.

use candle_core::Tensor;
use rayon::prelude::*;

/// Values per rayon task: large enough that scheduling costs nothing next to the work.
const TASK: usize = 1 << 16;

/// Round to nearest, ties to even, on the upper 16 bits, as a bf16 conversion does; NaN stays
/// NaN (its payload may change), ±∞ stays, values beyond bf16's range become ±∞.
#[inline]
fn round_one(x: f32) -> f32 {
    if x.is_nan() {
        return x;
    }
    let bits = x.to_bits();
    let lsb = (bits >> 16) & 1;
    f32::from_bits(bits.wrapping_add(0x7FFF + lsb) & 0xFFFF_0000)
}

fn round_in_place(values: &mut [f32]) {
    values.par_chunks_mut(TASK).for_each(|chunk| {
        for v in chunk {
            *v = round_one(*v);
        }
    });
}

/// `t` (f32 on the CPU) with every value rounded to bf16, still f32.
pub fn round_to_bf16(t: &Tensor) -> candle_core::Result<Tensor> {
    crate::cpu_map::map_f32(t, "round-to-bf16", round_in_place)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    #[test]
    fn equals_candles_bf16_conversion_on_every_kind_of_value() {
        // Ties, both neighbours of each tie, subnormals, huge values, the extremes, ±0, ±∞.
        let mut values = vec![
            0.0f32,
            -0.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MAX,
            f32::MIN,
            f32::MIN_POSITIVE,
            1.0e-40,
            -3.0e-39,
            3.389_531_4e38,
        ];
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        for i in 0..200_000u32 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let bits = state as u32;
            let x = f32::from_bits(bits);
            if !x.is_nan() {
                values.push(x);
            }
            // Exact ties and their neighbours on the bf16 grid.
            let tie = (bits & 0xFFFF_0000) | 0x8000;
            for b in [tie, tie - 1, tie + 1] {
                let x = f32::from_bits(b);
                if !x.is_nan() {
                    values.push(x);
                }
            }
            values.push(i as f32 * 1.000_123);
        }
        let t = Tensor::from_vec(values.clone(), values.len(), &Device::Cpu).unwrap();
        let want: Vec<f32> = t
            .to_dtype(DType::BF16)
            .unwrap()
            .to_dtype(DType::F32)
            .unwrap()
            .to_vec1()
            .unwrap();
        let have: Vec<f32> = round_to_bf16(&t).unwrap().to_vec1().unwrap();
        for ((x, h), w) in values.iter().zip(&have).zip(&want) {
            assert_eq!(h.to_bits(), w.to_bits(), "{x:e} ({:#010x})", x.to_bits());
        }
        let nan = Tensor::new(&[f32::NAN], &Device::Cpu).unwrap();
        assert!(round_to_bf16(&nan).unwrap().to_vec1::<f32>().unwrap()[0].is_nan());
    }

    #[test]
    fn a_strided_input_is_rounded_in_its_logical_order() {
        let t = Tensor::new(&[[1.0f32, 1.0 + 1.0 / 256.0], [2.0, 3.0]], &Device::Cpu).unwrap();
        let r = round_to_bf16(&t.t().unwrap()).unwrap();
        assert_eq!(
            r.to_vec2::<f32>().unwrap(),
            vec![vec![1.0, 2.0], vec![1.0, 3.0]]
        );
    }
}
