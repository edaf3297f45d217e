//! `log.jsonl`: one JSON object per optimiser step with every loss term and the learning rate.

use serde::{Deserialize, Serialize};

/// One optimiser step's record.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct StepLog {
    /// 1-based optimiser step.
    pub step: u64,
    /// Learning rate of the default group.
    pub lr: f64,
    /// Mean over the accumulated micro-batches of the criterion's total.
    pub loss: f64,
    /// Mean of each unweighted term, in `criterion::TERMS` order.
    pub factored_geometry: f64,
    pub world_points: f64,
    pub world_pose: f64,
    pub gravity: f64,
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
    /// Views per sample and samples per micro-batch of the step's last micro-batch.
    pub views: usize,
    pub samples: usize,
    pub seconds: f64,
}

/// Keeps the lines of `text` whose step is at most `step` (a resumed run drops the records
/// of steps after its checkpoint, which it will redo).
pub fn truncate_after(text: &str, step: u64) -> String {
    let mut out = String::new();
    for line in text.lines() {
        match serde_json::from_str::<StepLog>(line) {
            Ok(record) if record.step <= step => {
                out.push_str(line);
                out.push('\n');
            }
            _ => {}
        }
    }
    out
}
