//! What a checkpoint holds, compared with what a network of a given config needs, without
//! loading any tensor data (`geoff3d weights inspect`).

use crate::config::Variant;
use crate::error::Result;
use crate::family::AnyConfig;
use crate::params::{TensorEntry, WeightFile};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

pub use crate::family::parameter_manifest;

/// The network a checkpoint's keys belong to: `pi3`, `pi3x`, `geoff3d` or `vggt`.
pub fn detect_network(entries: &[TensorEntry]) -> Option<&'static str> {
    if entries.iter().any(|e| e.name == "aggregator.camera_token") {
        return Some("vggt");
    }
    detect_variant(entries).map(Variant::name)
}

/// The Pi3-family variant a checkpoint's keys belong to.
pub fn detect_variant(entries: &[TensorEntry]) -> Option<Variant> {
    let has = |k: &str| entries.iter().any(|e| e.name == k);
    if has("world_translation_encoder.net.0.weight") {
        Some(Variant::Geoff3d)
    } else if has("metric_token") || has("pose_inject_blk.0.norm1.weight") {
        Some(Variant::Pi3x)
    } else if has("point_head.proj.weight") {
        Some(Variant::Pi3)
    } else {
        None
    }
}

use crate::params::is_buffer;

pub struct InspectReport {
    /// `pi3`, `pi3x`, `geoff3d` or `vggt`.
    pub network: Option<&'static str>,
    pub tensors: usize,
    /// Values of all parameters (buffers excluded).
    pub parameters: usize,
    /// Tensor count per stored dtype.
    pub dtypes: BTreeMap<String, usize>,
    /// Config the keys were checked against.
    pub config_name: String,
    pub missing: Vec<String>,
    pub mismatched: Vec<String>,
    pub unexpected: Vec<String>,
}

/// Inspect a checkpoint; keys are checked against `cfg`, or against the full preset of the
/// detected network when no config is given. A VGGT checkpoint's tracking head, which is not
/// built, is not counted as unexpected.
pub fn inspect(path: &Path, cfg: Option<&AnyConfig>) -> Result<InspectReport> {
    let file = WeightFile::open(path)?;
    let entries = file.entries();
    let network = detect_network(entries);
    let mut dtypes = BTreeMap::new();
    for e in entries {
        *dtypes
            .entry(format!("{:?}", e.dtype).to_lowercase())
            .or_insert(0) += 1;
    }
    let parameters = entries
        .iter()
        .filter(|e| !is_buffer(&e.name))
        .map(|e| e.shape.iter().product::<usize>())
        .sum();
    let reference = match (cfg, network) {
        (Some(c), _) => Some(c.clone()),
        (None, Some(name)) => AnyConfig::preset(name),
        (None, None) => None,
    };
    let (mut missing, mut mismatched, mut unexpected) = (Vec::new(), Vec::new(), Vec::new());
    let config_name = reference
        .as_ref()
        .map(|c| c.model_name().to_string())
        .unwrap_or_else(|| "none (variant not recognised)".into());
    if let Some(c) = &reference {
        let want = c.manifest()?;
        let have: HashMap<&str, &TensorEntry> =
            entries.iter().map(|e| (e.name.as_str(), e)).collect();
        for (name, shape) in &want {
            match have.get(name.as_str()) {
                None => missing.push(name.clone()),
                Some(e) if &e.shape != shape => {
                    mismatched.push(format!("{name}: file {:?} vs model {:?}", e.shape, shape))
                }
                Some(_) => {}
            }
        }
        let wanted: std::collections::HashSet<&str> =
            want.iter().map(|(n, _)| n.as_str()).collect();
        let not_built = |name: &str| {
            matches!(c, AnyConfig::Vggt(_)) && crate::vggt::network::is_tracking_key(name)
        };
        unexpected = entries
            .iter()
            .filter(|e| !wanted.contains(e.name.as_str()) && !not_built(&e.name))
            .map(|e| e.name.clone())
            .collect();
    }
    Ok(InspectReport {
        network,
        tensors: entries.len(),
        parameters,
        dtypes,
        config_name,
        missing,
        mismatched,
        unexpected,
    })
}
