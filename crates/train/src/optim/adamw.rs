//! AdamW (decoupled weight decay) as `torch.optim.AdamW`: per step t, for each parameter p with
//! gradient g, learning rate lr and weight decay λ:
//! p ← p·(1 − lr·λ); m ← β₁m + (1 − β₁)g; v ← β₂v + (1 − β₂)g²;
//! p ← p − (lr/(1 − β₁ᵗ))·m/(√v/√(1 − β₂ᵗ) + ε).

use candle_core::{Result, Tensor, Var};

/// β₁, β₂ and ε.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamWSettings {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl Default for AdamWSettings {
    /// The authors' (0.9, 0.95) with PyTorch's ε = 1e-8.
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.95,
            eps: 1e-8,
        }
    }
}

/// The optimiser's state: the moment estimates of every parameter and the step count.
#[derive(Debug)]
pub struct AdamW {
    pub settings: AdamWSettings,
    /// Steps taken.
    pub step: u64,
    /// First and second moments, one pair per parameter, in the parameters' order.
    pub moments: Vec<(Tensor, Tensor)>,
}

impl AdamW {
    /// Fresh state (zero moments) for `params`.
    pub fn new(params: &[&Var], settings: AdamWSettings) -> Result<Self> {
        let moments = params
            .iter()
            .map(|p| Ok((p.zeros_like()?, p.zeros_like()?)))
            .collect::<Result<_>>()?;
        Ok(Self {
            settings,
            step: 0,
            moments,
        })
    }

    /// One update of every parameter from its gradient, with its learning rate and decay.
    pub fn update(
        &mut self,
        params: &[&Var],
        grads: &[Tensor],
        lr: &[f64],
        decay: &[f64],
    ) -> Result<()> {
        if params.len() != self.moments.len() || grads.len() != params.len() {
            candle_core::bail!(
                "AdamW: {} parameters, {} gradients, state for {}",
                params.len(),
                grads.len(),
                self.moments.len()
            );
        }
        self.step += 1;
        let s = self.settings;
        let t = self.step as i32;
        let bias1 = 1.0 - s.beta1.powi(t);
        let bias2_sqrt = (1.0 - s.beta2.powi(t)).sqrt();
        for (i, (p, g)) in params.iter().zip(grads).enumerate() {
            // The state never holds a graph (see the trainer's detached gradients).
            let g = &g.detach();
            let (m, v) = &self.moments[i];
            // m + (1 − β₁)(g − m): PyTorch's `lerp_`, the same value with its rounding.
            let m = (m + ((g - m)? * (1.0 - s.beta1))?)?;
            let v = ((v * s.beta2)? + (g.sqr()? * (1.0 - s.beta2))?)?;
            let decayed = (p.as_tensor() * (1.0 - lr[i] * decay[i]))?;
            let denom = ((v.sqrt()? / bias2_sqrt)? + s.eps)?;
            let update = ((&m / denom)? * (lr[i] / bias1))?;
            p.set(&(decayed - update)?.detach())?;
            self.moments[i] = (m.detach(), v.detach());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// Gradients from backprop reference their graph; the state must not keep it (a leak of
    /// every step's graph, 24 GB after twenty steps of a small network, before this rule).
    #[test]
    fn state_holds_no_graph() {
        let p = Var::new(&[1.0f32, -2.0], &Device::Cpu).unwrap();
        let g = (p.as_tensor() * 3.0).unwrap(); // tracked, as a backprop gradient can be
        assert!(g.track_op());
        let mut opt = AdamW::new(&[&p], AdamWSettings::default()).unwrap();
        opt.update(&[&p], &[g], &[0.1], &[0.0]).unwrap();
        assert!(!opt.moments[0].0.track_op() && !opt.moments[0].1.track_op());
    }
}
