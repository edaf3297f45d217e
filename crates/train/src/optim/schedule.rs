//! `linear_warmup_half_cycle_cosine_decay`: lr = lr₀·e/w during the warm-up, then
//! min + (lr₀ − min)·½(1 + cos(π(e − w)/(E − w))), with e the (fractional) position in the run.

/// The learning rate at `progress` ∈ [0, 1] of the run, with a warm-up of `warmup` (a fraction
/// of the run: the authors' 2 of 80 epochs in stage 1, 2 of 10 in stage 2).
pub fn learning_rate(lr: f64, min_lr: f64, progress: f64, warmup: f64) -> f64 {
    if progress < warmup {
        return lr * progress / warmup;
    }
    let span = (1.0 - warmup).max(f64::MIN_POSITIVE);
    let t = ((progress - warmup) / span).min(1.0);
    min_lr + (lr - min_lr) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warm_up_peak_and_floor() {
        assert_eq!(learning_rate(1e-4, 1e-7, 0.0, 0.025), 0.0);
        assert!((learning_rate(1e-4, 1e-7, 0.0125, 0.025) - 5e-5).abs() < 1e-15);
        assert!((learning_rate(1e-4, 1e-7, 0.025, 0.025) - 1e-4).abs() < 1e-15);
        assert!((learning_rate(1e-4, 1e-7, 1.0, 0.025) - 1e-7).abs() < 1e-15);
        let mid = learning_rate(1e-4, 1e-7, 0.5125, 0.025);
        assert!((mid - (1e-7 + (1e-4 - 1e-7) * 0.5)).abs() < 1e-15);
    }
}
