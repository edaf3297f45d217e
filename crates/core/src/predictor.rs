//! The interface between SLRF and a bounded-view predictor (a network or the simulated
//! predictor): what a chunk looks like going in, what comes out, and what priors a predictor
//! can use.

use crate::{Pinhole, Se3, Vec3};
use serde::{Deserialize, Serialize};

/// An 8-bit RGB image, row-major, `width × height × 3`.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

/// A dense per-pixel map of f32 values (depth in metres with 0 = invalid, or confidence),
/// row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Map2 {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

impl Map2 {
    pub fn zeros(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            data: vec![0.0; width as usize * height as usize],
        }
    }

    pub fn get(&self, u: u32, v: u32) -> f32 {
        self.data[v as usize * self.width as usize + u as usize]
    }

    pub fn len(&self) -> usize {
        self.data.len()
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
}

/// Where a predictor's outputs live.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputFrame {
    /// The (normalised) frame of the translation priors it was given: Z up, metric.
    World,
    /// An arbitrary similarity frame (e.g. the first camera's); SLRF must place it by Sim(3).
    Arbitrary,
}

/// Which priors a predictor uses and where its outputs are.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Capabilities {
    pub translation_prior: bool,
    pub rotation_prior: bool,
    pub intrinsics_prior: bool,
    pub depth_prior: bool,
    pub output_frame: OutputFrame,
    /// Largest number of views per call.
    pub max_views: usize,
    /// Whether `ChunkView::image` must be filled (networks); a predictor backed by ground
    /// truth does without, which saves decoding every image twice.
    pub needs_images: bool,
}

/// One view of a chunk as the predictor sees it. Priors are already expressed in the chunk's
/// normalised frame (SPEC-SLRF §5) by the caller.
#[derive(Clone, Debug)]
pub struct ChunkView {
    /// Image name as in the scene (predictors with ground truth look views up by it).
    pub name: String,
    /// Index of the view in the scene.
    pub scene_index: usize,
    /// Working resolution of the outputs.
    pub width: u32,
    pub height: u32,
    /// RGB at the working resolution, when the predictor needs pixels.
    pub image: Option<RgbImage>,
    pub translation_prior: Option<Vec3>,
    /// Camera-to-world rotation prior.
    pub rotation_prior: Option<crate::Mat3>,
    /// Intrinsics at the working resolution.
    pub intrinsics: Option<Pinhole>,
    /// Depth prior at the working resolution (0 = no prior at that pixel: the per-view mask).
    pub depth_prior: Option<Map2>,
    /// Core (true) or seam (false) view of the chunk.
    pub is_core: bool,
}

/// A chunk handed to a predictor.
#[derive(Clone, Debug)]
pub struct ChunkInput {
    /// Position of the chunk in processing order.
    pub chunk_id: usize,
    /// The run seed, for predictors that draw random numbers.
    pub seed: u64,
    /// Normalisation of SPEC-SLRF §5: priors are (x − centre)/scale.
    pub centre: Vec3,
    pub scale: f64,
    pub views: Vec<ChunkView>,
}

/// The prediction for one view.
#[derive(Clone, Debug)]
pub struct ViewPrediction {
    pub c2w: Se3,
    pub intrinsics: Pinhole,
    /// z-depth (0 = invalid).
    pub depth: Map2,
    pub confidence: Map2,
    /// World points (in the output frame), row-major `[x, y, z]` per pixel.
    pub points: Vec<[f32; 3]>,
}

/// The prediction for a chunk, views in the input order.
#[derive(Clone, Debug)]
pub struct ChunkPrediction {
    pub frame: OutputFrame,
    pub views: Vec<ViewPrediction>,
}

/// Why a prediction failed.
#[derive(Debug, thiserror::Error)]
pub enum PredictError {
    #[error("chunk has {got} views, the predictor takes at most {max}")]
    TooManyViews { got: usize, max: usize },
    #[error("view {name}: {reason}")]
    BadView { name: String, reason: String },
    #[error("predictor failed: {0}")]
    Failed(String),
}

/// A bounded-view feed-forward predictor.
pub trait Predictor: Send + Sync {
    /// Short name for reports (`simulated:anchored`, `geoff3d`, …).
    fn name(&self) -> String;
    fn capabilities(&self) -> Capabilities;
    /// Predict cameras, depth, confidence and points for every view of the chunk.
    fn predict(&self, input: &ChunkInput) -> Result<ChunkPrediction, PredictError>;
}
