//! The GeoFF3D training criterion of both stages (SPEC-TRAIN §5):
//! L = w_A·A + w_B·B + w_C·C + w_D·D with
//! A the factored geometry in the view-0 frame (with normal and gradient losses on synthetic
//! samples), B the world points, C the world poses and D the gravity direction.
//!
//! Everything is a candle graph, so `loss.backward()` gives the gradients the reference
//! back-propagates, stop-gradients included. Choices made from values (the top-5 % exclusion,
//! the quaternion branch and sign, the samples with valid pixels) are taken on the host from the
//! detached values, as the reference's sort, argmax and indexing do.

mod exclusion;
mod factored;
mod gravity;
pub mod inputs;
mod named;
pub mod ops;
pub mod quaternion;
mod scale;
mod surface;
mod world;

pub use factored::LOSS_SETS;
pub use inputs::{GroundTruth, NetworkOutputs, Predictions};
pub use named::{evaluate_named, NamedEvaluation};

use crate::error::Result;
use candle_core::Tensor;

/// The two training stages of the paper's recipe.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// 224 px, world points without gradient into the local geometry.
    One,
    /// 518 px, everything in the graph.
    Two,
}

impl Stage {
    /// Stage from its number (1 or 2).
    pub fn from_number(n: u8) -> Option<Self> {
        match n {
            1 => Some(Self::One),
            2 => Some(Self::Two),
            _ => None,
        }
    }
}

/// The four terms, in the order the weights are listed.
pub const TERMS: [&str; 4] = [
    "factored_geometry_excl",
    "world_points_excl",
    "world_pose",
    "gravity",
];

/// One loss set's contribution of one view to term A or B (they sum to the term).
#[derive(Debug, Clone)]
pub struct Part {
    pub term: &'static str,
    pub set: String,
    pub view: usize,
    pub value: Tensor,
}

impl Part {
    /// `part.<term>.<set>.view<i>`, the fixtures' key.
    pub fn key(&self) -> String {
        format!("part.{}.{}.view{}", self.term, self.set, self.view)
    }
}

/// The criterion's value, its unweighted terms (in [`TERMS`] order) and their parts.
#[derive(Debug, Clone)]
pub struct LossReport {
    pub total: Tensor,
    pub terms: [Tensor; 4],
    pub parts: Vec<Part>,
}

/// The criterion of one stage.
#[derive(Debug, Clone, Copy)]
pub struct Criterion {
    /// Weights of A, B, C, D.
    pub weights: [f32; 4],
    /// Term B sees the local geometry only through a stop-gradient (stage 1).
    pub detach_world_geometry: bool,
}

impl Criterion {
    /// The stage's YAML settings: stage 1 0.5/1/0.2/1 with detached geometry in B, stage 2
    /// 1/0.5/0.2/1 with everything in the graph.
    pub fn for_stage(stage: Stage) -> Self {
        match stage {
            Stage::One => Self {
                weights: [0.5, 1.0, 0.2, 1.0],
                detach_world_geometry: true,
            },
            Stage::Two => Self {
                weights: [1.0, 0.5, 0.2, 1.0],
                detach_world_geometry: false,
            },
        }
    }

    /// Evaluates the criterion on a batch.
    pub fn evaluate(&self, gt: &GroundTruth, pred: &Predictions) -> Result<LossReport> {
        let (a, mut parts) = factored::factored_geometry(gt, pred)?;
        let (b, world_parts) = world::world_points(gt, pred, self.detach_world_geometry)?;
        parts.extend(world_parts);
        let c = world::world_pose(gt, pred)?;
        let d = gravity::gravity(gt, pred)?;
        let terms = [a, b, c, d];
        let mut total = terms[0].zeros_like()?;
        for (term, &w) in terms.iter().zip(&self.weights) {
            // The weight as the f32 the reference multiplies by.
            total = (total + term.affine(w as f64, 0.0)?)?;
        }
        Ok(LossReport {
            total,
            terms,
            parts,
        })
    }
}

/// What the training loop back-propagates before dividing by the accumulation count: the loss
/// scaled by 2/V (`scale_loss_by_num_views`; 1 for two views).
pub fn scale_by_views(total: &Tensor, views: usize) -> Result<Tensor> {
    Ok((total * (2.0 / views as f64))?)
}
