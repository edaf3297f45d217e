//! Rotary position embeddings: RoPE2D of the decoders (row on the first half of each head,
//! column on the second, NeoX split-half rotation) and the 1-D rotations used inside PRoPE.

use crate::error::Result;
use candle_core::{Device, Tensor, D};

/// cos/sin tables (T, F) for one axis: angle[t][k] = pos[t] · freq[k].
#[derive(Clone)]
pub struct AxisTable {
    pub cos: Tensor,
    pub sin: Tensor,
}

impl AxisTable {
    pub fn new(positions: &[f32], freqs: &[f32], device: &Device) -> Result<Self> {
        let mut cos = Vec::with_capacity(positions.len() * freqs.len());
        let mut sin = Vec::with_capacity(positions.len() * freqs.len());
        for &p in positions {
            for &f in freqs {
                // The reference multiplies in f32 and takes cos/sin of that f32 angle.
                let a = (p * f) as f64;
                cos.push(a.cos() as f32);
                sin.push(a.sin() as f32);
            }
        }
        let shape = (positions.len(), freqs.len());
        Ok(Self {
            cos: Tensor::from_vec(cos, shape, device)?,
            sin: Tensor::from_vec(sin, shape, device)?,
        })
    }

    pub fn clone_table(&self) -> Self {
        Self {
            cos: self.cos.clone(),
            sin: self.sin.clone(),
        }
    }

    /// The same table with the rotation reversed (sin negated).
    pub fn inverse(&self) -> Result<Self> {
        Ok(Self {
            cos: self.cos.clone(),
            sin: self.sin.neg()?,
        })
    }

    /// Rotate `x` (B, H, T, 2F) by split-half rotation: [a·cos − b·sin, b·cos + a·sin].
    /// candle's rope kernel has no backward pass (its output would silently stop a gradient),
    /// so with a gradient to keep the rotation is composed from tensor operations.
    pub fn rotate(&self, x: &Tensor) -> Result<Tensor> {
        if x.track_op() {
            let f = x.dim(D::Minus1)? / 2;
            let (a, b) = (x.narrow(D::Minus1, 0, f)?, x.narrow(D::Minus1, f, f)?);
            let first = (a.broadcast_mul(&self.cos)? - b.broadcast_mul(&self.sin)?)?;
            let second = (b.broadcast_mul(&self.cos)? + a.broadcast_mul(&self.sin)?)?;
            return Ok(Tensor::cat(&[first, second], D::Minus1)?);
        }
        Ok(candle_nn::rotary_emb::rope(
            &x.contiguous()?,
            &self.cos,
            &self.sin,
        )?)
    }
}

/// Token positions of the decoders: (row, col) per token.
#[derive(Clone, Debug, PartialEq)]
pub struct Positions {
    pub rows: Vec<f32>,
    pub cols: Vec<f32>,
}

impl Positions {
    /// One view: `registers` tokens at (0, 0), then the h×w patches at (row + 1, col + 1).
    pub fn view(registers: usize, h: usize, w: usize) -> Self {
        let mut rows = vec![0.0; registers];
        let mut cols = vec![0.0; registers];
        for r in 0..h {
            for c in 0..w {
                rows.push((r + 1) as f32);
                cols.push((c + 1) as f32);
            }
        }
        Self { rows, cols }
    }

    /// The positions repeated for `n` views laid end to end (global attention).
    pub fn repeat(&self, n: usize) -> Self {
        Self {
            rows: self.rows.repeat(n),
            cols: self.cols.repeat(n),
        }
    }

    pub fn len(&self) -> usize {
        self.rows.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
}

/// RoPE2D (`base` 100) for one head dim and set of positions.
#[derive(Clone)]
pub struct Rope2d {
    y: AxisTable,
    x: AxisTable,
    half: usize,
}

impl Rope2d {
    pub fn new(base: f64, head_dim: usize, pos: &Positions, device: &Device) -> Result<Self> {
        let half = head_dim / 2;
        // inv_freq[k] = 1 / base^(2k/half), k < half/2, as the reference computes it in f32.
        let freqs: Vec<f32> = (0..half / 2)
            .map(|k| (1.0 / base.powf((2 * k) as f64 / half as f64)) as f32)
            .collect();
        Ok(Self {
            y: AxisTable::new(&pos.rows, &freqs, device)?,
            x: AxisTable::new(&pos.cols, &freqs, device)?,
            half,
        })
    }

    /// Apply to q or k of shape (B, H, T, head_dim).
    pub fn apply(&self, t: &Tensor) -> Result<Tensor> {
        let ty = self.y.rotate(&t.narrow(D::Minus1, 0, self.half)?)?;
        let tx = self.x.rotate(&t.narrow(D::Minus1, self.half, self.half)?)?;
        Ok(Tensor::cat(&[ty, tx], D::Minus1)?)
    }
}
