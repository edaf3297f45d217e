//! The two families of networks behind one name: the Pi3 family ([`Network`]: Pi3, Pi3X,
//! GeoFF3D) and VGGT ([`Vggt`]). `geoff3d weights` and the benchmarks take either through a
//! preset or a config file; the config's `model` name says which family it is.

use crate::config::read_config_file;
use crate::config::ModelConfig;
use crate::error::Result;
use crate::network::{Inputs, Network};
use crate::params::{LoadReport, Params, ShapeRecorder, WeightFile};
use crate::precision::Precision;
use crate::runner::network_from_file;
use crate::trace::Trace;
use crate::vggt::config::is_vggt_name;
use crate::vggt::network::vggt_from_file;
use crate::vggt::{Heads, Vggt, VggtConfig};
use candle_core::{Device, Tensor};
use std::collections::BTreeMap;
use std::path::Path;

/// A config of either family.
// One or two of these live at a time; boxing the larger variant would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub enum AnyConfig {
    Pi3(ModelConfig),
    Vggt(VggtConfig),
}

impl AnyConfig {
    /// A preset (`pi3`, `pi3x`, `geoff3d`, `vggt`) or the path of a config JSON file, read
    /// once; its `model` name says the family.
    pub fn from_preset_or_file(spec: &str) -> Result<Self> {
        if let Some(cfg) = Self::preset(spec) {
            return Ok(cfg);
        }
        let (text, path) = read_config_file(spec)?;
        #[derive(serde::Deserialize)]
        struct Named {
            model: String,
        }
        // A file without a readable name is left to the Pi3 family's parser to report.
        let vggt = serde_json::from_str::<Named>(&text).is_ok_and(|n| is_vggt_name(&n.model));
        Ok(if vggt {
            Self::Vggt(VggtConfig::from_json(&text, path)?)
        } else {
            Self::Pi3(ModelConfig::from_json(&text, path)?)
        })
    }

    /// The full preset of a network name, if it is one.
    pub fn preset(name: &str) -> Option<Self> {
        if name == "vggt" {
            return Some(Self::Vggt(VggtConfig::full_size()));
        }
        ModelConfig::preset(name).map(Self::Pi3)
    }

    pub fn model_name(&self) -> &str {
        match self {
            Self::Pi3(c) => &c.model,
            Self::Vggt(c) => &c.model,
        }
    }

    /// Every parameter of the network in `state_dict()` order, without allocating it.
    pub fn manifest(&self) -> Result<Vec<(String, Vec<usize>)>> {
        match self {
            Self::Pi3(c) => parameter_manifest(c),
            Self::Vggt(c) => vggt_manifest(c),
        }
    }
}

/// Every parameter (and persistent buffer) of `cfg`'s network in `state_dict()` order, from the
/// config alone: modules receive zero-stride placeholders, so nothing of the model's size is
/// allocated.
pub fn parameter_manifest(cfg: &ModelConfig) -> Result<Vec<(String, Vec<usize>)>> {
    let mut rec = ShapeRecorder::new();
    Network::load(cfg, &mut Params::new(&mut rec), &Device::Cpu)?;
    Ok(rec.entries)
}

/// [`parameter_manifest`] for VGGT.
pub fn vggt_manifest(cfg: &VggtConfig) -> Result<Vec<(String, Vec<usize>)>> {
    let mut rec = ShapeRecorder::new();
    Vggt::load(cfg, &mut Params::new(&mut rec), &Device::Cpu)?;
    Ok(rec.entries)
}

/// A loaded network of either family.
// One lives per process; its tensors are on the heap whatever the variant.
#[allow(clippy::large_enum_variant)]
pub enum AnyNetwork {
    Pi3(Network),
    Vggt(Vggt),
}

impl AnyNetwork {
    /// One forward pass on fixture-named inputs; returns the final outputs and every recorded
    /// intermediate. VGGT reads `imgs` only.
    pub fn run_traced(&self, inputs: &Inputs) -> Result<BTreeMap<String, Tensor>> {
        match self {
            Self::Pi3(net) => crate::runner::run_traced(net, inputs),
            Self::Vggt(net) => {
                let mut trace = Trace::recording();
                let outputs = net.forward(&inputs.imgs, Heads { points: true }, &mut trace)?;
                let mut all = trace.into_tensors();
                all.extend(outputs);
                Ok(all)
            }
        }
    }

    /// One forward pass without recording intermediates (for timing).
    pub fn forward(&self, inputs: &Inputs) -> Result<BTreeMap<String, Tensor>> {
        match self {
            Self::Pi3(net) => net.forward(inputs, &mut Trace::off()),
            Self::Vggt(net) => net.forward(&inputs.imgs, Heads { points: true }, &mut Trace::off()),
        }
    }
}

/// Build `cfg`'s network from a checkpoint path (safetensors or `.pth`).
pub fn load_any(
    cfg: &AnyConfig,
    weights: &Path,
    device: &Device,
    precision: Precision,
) -> Result<(AnyNetwork, LoadReport)> {
    let file = WeightFile::open(weights)?;
    Ok(match cfg {
        AnyConfig::Pi3(c) => {
            let (net, report) = network_from_file(c, &file, device, precision)?;
            (AnyNetwork::Pi3(net), report)
        }
        AnyConfig::Vggt(c) => {
            let (net, report) = vggt_from_file(c, &file, device, precision)?;
            (AnyNetwork::Vggt(net), report)
        }
    })
}
