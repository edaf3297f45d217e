//! Where the trainable weights start (SPEC-TRAIN §6, "Initialisation"): a checkpoint (Pi3X or
//! GeoFF3D, `--init`), with every parameter it lacks taking the constructor's initialisation,
//! or the constructor's initialisation for all (`--model-config`).

use candle_core::{Device, Tensor};
use geoff3d_core::hash::fnv1a64;
use geoff3d_core::rng::{normal, rng_for, Stage as RngStage};
use geoff3d_model::params::{CheckpointSource, ParamSource, WeightFile};
use geoff3d_model::Result;
use rand::Rng as _;

/// The stream of the constructor initialisation (one generator per parameter name).
const INIT_STREAM: RngStage = RngStage::Other(41);

/// GeoFF3D's prior layers that its constructor zeroes, so that a Pi3X start is unchanged until
/// training teaches them: the last layer of each world MLP, the ray embedding, the depth token.
pub fn zero_initialised(name: &str) -> bool {
    name.starts_with("ray_embed.")
        || name == "depth_emb"
        || name.starts_with("world_translation_encoder.net.2.")
        || name.starts_with("world_rotation_encoder.net.2.")
}

/// PyTorch's constructor initialisation, per parameter from its name and shape: weights of
/// linear and convolution layers U(±1/√fan_in) (`kaiming_uniform_(a=√5)`), biases 0,
/// normalisation weights 1, LayerScale gammas 1 in the DINOv2 encoders and 0.01 in the
/// decoders (the two constructors' `init_values`), tokens and position embeddings
/// N(0, 0.02²), the GeoFF3D prior layers 0 ([`zero_initialised`]). Each parameter's values come
/// from its own generator (seed, name), so they do not depend on the order of requests.
pub struct ConstructorInit {
    pub seed: u64,
    pub device: Device,
}

impl ParamSource for ConstructorInit {
    fn get(&mut self, name: &str, shape: &[usize]) -> Result<Tensor> {
        let n: usize = shape.iter().product();
        let leaf = name.rsplit('.').next().unwrap_or(name);
        let mut rng = rng_for(self.seed, INIT_STREAM, fnv1a64(name.bytes()));
        let values: Vec<f32> = if name == "image_mean" {
            vec![0.485, 0.456, 0.406]
        } else if name == "image_std" {
            vec![0.229, 0.224, 0.225]
        } else if zero_initialised(name) || leaf == "bias" {
            vec![0.0; n]
        } else if leaf == "gamma" {
            let encoder = name.starts_with("encoder.") || name.starts_with("depth_encoder.");
            vec![if encoder { 1.0 } else { 0.01 }; n]
        } else if leaf == "weight" && shape.len() == 1 {
            vec![1.0; n]
        } else if leaf == "weight" {
            let fan_in: usize = shape[1..].iter().product();
            let bound = 1.0 / (fan_in.max(1) as f64).sqrt();
            (0..n)
                .map(|_| rng.gen_range(-bound..bound) as f32)
                .collect()
        } else {
            (0..n).map(|_| (0.02 * normal(&mut rng)) as f32).collect()
        };
        Tensor::from_vec(values, shape, &self.device).map_err(|e| {
            geoff3d_model::ModelError::Tensor {
                context: name.to_string(),
                source: e,
            }
        })
    }
}

/// A checkpoint's tensors where it has them under the right shape, the constructor's for the
/// rest (recorded in `missing`).
pub struct CheckpointOrConstructor<'a> {
    pub checkpoint: CheckpointSource<'a>,
    pub file: &'a WeightFile,
    pub fallback: ConstructorInit,
    pub missing: Vec<String>,
}

impl ParamSource for CheckpointOrConstructor<'_> {
    fn get(&mut self, name: &str, shape: &[usize]) -> Result<Tensor> {
        match self.file.entry(name) {
            Some(e) if e.shape == shape => self.checkpoint.get(name, shape),
            _ => {
                self.missing.push(name.to_string());
                self.fallback.get(name, shape)
            }
        }
    }
}
