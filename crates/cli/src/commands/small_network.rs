//! The small GeoFF3D trained by this project (`models/geoff3d-small/README.md`), embedded in
//! the binary so that the demo and the benchmarks that need a real network run without a
//! download.

use crate::commands::flag_defaults;
use crate::commands::reconstruct::RunOptions;
use anyhow::{Context, Result};
use std::path::Path;

const WEIGHTS: &[u8] = include_bytes!("../../../../models/geoff3d-small/weights.safetensors");
const CONFIG: &str = include_str!("../../../../models/geoff3d-small/config.json");
/// Its training resolution (long side), which it is run at.
pub const SIDE: u32 = 112;

/// Writes the network's weights and config into `dir` and returns the run options that
/// select it (`--predictor geoff3d --weights … --model-config … --max-side 112`), every other
/// option at its default.
pub fn run_options(dir: &Path) -> Result<RunOptions> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let weights = dir.join("weights.safetensors");
    let config = dir.join("config.json");
    std::fs::write(&weights, WEIGHTS)
        .with_context(|| format!("cannot write {}", weights.display()))?;
    std::fs::write(&config, CONFIG)
        .with_context(|| format!("cannot write {}", config.display()))?;
    Ok(RunOptions {
        predictor: "geoff3d".into(),
        weights: Some(weights),
        model_config: Some(config.display().to_string()),
        max_side: SIDE,
        ..flag_defaults()
    })
}
