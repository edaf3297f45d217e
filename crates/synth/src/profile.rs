//! Error profiles of the simulated predictor, read from TOML. The shipped profiles
//! (`profiles/anchored.toml`, `profiles/free.toml`) are embedded; a user file may start from
//! either (`base = "free"`, default `anchored`) and override any subset of keys.

use crate::error::SynthError;
use geoff3d_core::predictor::OutputFrame;
use serde::Deserialize;
use std::path::Path;

const ANCHORED_TOML: &str = include_str!("../profiles/anchored.toml");
const FREE_TOML: &str = include_str!("../profiles/free.toml");

/// Per-chunk similarity error, applied about the chunk's centroid.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ChunkError {
    pub scale_sigma: f64,
    pub yaw_sigma_deg: f64,
    pub tilt_sigma_deg: f64,
    pub translation_sigma_m: f64,
}

/// Smooth per-chunk deformation, relative to the chunk's half-extent.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Deformation {
    pub bow_sigma: f64,
    pub scale_drift_sigma: f64,
}

/// Per-view camera noise.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ViewError {
    pub centre_sigma_m: f64,
    pub rotation_sigma_deg: f64,
    pub focal_sigma: f64,
}

/// Per-view depth error, relative to the true depth.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DepthError {
    pub bias_sigma: f64,
    pub warp_sigma: f64,
    pub pixel_noise_sigma: f64,
    pub edge_threshold: f64,
    pub edge_outlier_fraction: f64,
    pub outlier_sigma: f64,
}

/// Effect of a depth prior.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DepthPrior {
    pub shrink: f64,
}

/// How confidence follows the error.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Confidence {
    pub error_scale: f64,
}

/// The random output frame of an `arbitrary`-frame predictor.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FreeFrame {
    pub scale_min: f64,
    pub scale_max: f64,
    pub translation_sigma: f64,
}

/// Output frame as written in TOML.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum FrameKind {
    World,
    Arbitrary,
}

impl From<FrameKind> for OutputFrame {
    fn from(k: FrameKind) -> Self {
        match k {
            FrameKind::World => OutputFrame::World,
            FrameKind::Arbitrary => OutputFrame::Arbitrary,
        }
    }
}

/// A complete error profile (every number a setting; see the shipped TOML for meanings).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    /// Name for reports (`anchored`, `free`, or the user file's stem); not read from TOML.
    #[serde(skip)]
    pub name: String,
    pub max_views: usize,
    pub output_frame: FrameKind,
    pub chunk: ChunkError,
    pub deformation: Deformation,
    pub view: ViewError,
    pub depth: DepthError,
    pub depth_prior: DepthPrior,
    pub confidence: Confidence,
    pub free_frame: FreeFrame,
    /// Optional; absent in the shipped profiles.
    #[serde(default)]
    pub timing: Timing,
}

/// Wall time the simulated predictor spends per chunk on top of its own computation. It takes
/// no CPU (the thread sleeps), standing in for a network running on an accelerator, so the
/// work SLRF does around the predictor can be measured against a known predictor time.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Timing {
    /// Seconds per chunk prediction (default 0).
    #[serde(default)]
    pub seconds_per_chunk: f64,
}

fn parse_table(text: &str, source: &str) -> Result<toml::Table, SynthError> {
    text.parse::<toml::Table>()
        .map_err(|e| SynthError::Profile {
            source_name: source.to_string(),
            message: e.to_string(),
        })
}

/// Overlay `over` onto `base`, table by table.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

impl Profile {
    /// The shipped `anchored` profile (GeoFF3D-like, world frame).
    pub fn anchored() -> Profile {
        Self::from_toml_str(ANCHORED_TOML, "anchored").expect("shipped anchored profile parses")
    }

    /// The shipped `free` profile (Pi3X/VGGT-like, arbitrary frame).
    pub fn free() -> Profile {
        Self::from_toml_str(FREE_TOML, "free").expect("shipped free profile parses")
    }

    /// Parse a profile. The text may name `base = "anchored" | "free"` (default anchored) and
    /// give only the keys it changes.
    pub fn from_toml_str(text: &str, name: &str) -> Result<Profile, SynthError> {
        let mut over = parse_table(text, name)?;
        let base_name = match over.remove("base") {
            None => None,
            Some(toml::Value::String(s)) => Some(s),
            Some(other) => {
                return Err(SynthError::Profile {
                    source_name: name.to_string(),
                    message: format!("`base` must be \"anchored\" or \"free\", found {other}"),
                })
            }
        };
        let mut table = match base_name.as_deref() {
            None | Some("anchored") => parse_table(ANCHORED_TOML, "anchored")?,
            Some("free") => parse_table(FREE_TOML, "free")?,
            Some(other) => {
                return Err(SynthError::Profile {
                    source_name: name.to_string(),
                    message: format!(
                        "unknown base profile {other:?} (expected \"anchored\" or \"free\")"
                    ),
                })
            }
        };
        merge(&mut table, over);
        let mut p: Profile =
            table
                .try_into()
                .map_err(|e: toml::de::Error| SynthError::Profile {
                    source_name: name.to_string(),
                    message: e.to_string(),
                })?;
        p.name = name.to_string();
        p.validate()?;
        Ok(p)
    }

    /// `anchored`, `free`, `exact` (anchored without any error: the ground truth), or the
    /// path of a TOML file.
    pub fn load(spec: &str) -> Result<Profile, SynthError> {
        match spec {
            "anchored" => Ok(Self::anchored()),
            "free" => Ok(Self::free()),
            "exact" => {
                let mut p = Self::anchored().without_errors();
                p.name = "exact".into();
                Ok(p)
            }
            path => {
                let p = Path::new(path);
                if !p.is_file() {
                    return Err(SynthError::Profile {
                        source_name: path.to_string(),
                        message: "not a built-in profile (`anchored`, `free`, `exact`) and no such profile \
                                  file (a TOML file with the error terms, see docs/synthetic.md)"
                            .into(),
                    });
                }
                let text = std::fs::read_to_string(p).map_err(|e| SynthError::io(p, e))?;
                let name = p
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_else(|| path.to_string());
                Self::from_toml_str(&text, &name).map_err(|e| match e {
                    SynthError::Profile { message, .. } => SynthError::Profile {
                        source_name: path.to_string(),
                        message,
                    },
                    other => other,
                })
            }
        }
    }

    /// The same profile with every error set to zero: the predictor then returns the ground
    /// truth (in its output frame).
    pub fn without_errors(mut self) -> Profile {
        self.chunk = ChunkError {
            scale_sigma: 0.0,
            yaw_sigma_deg: 0.0,
            tilt_sigma_deg: 0.0,
            translation_sigma_m: 0.0,
        };
        self.deformation = Deformation {
            bow_sigma: 0.0,
            scale_drift_sigma: 0.0,
        };
        self.view = ViewError {
            centre_sigma_m: 0.0,
            rotation_sigma_deg: 0.0,
            focal_sigma: 0.0,
        };
        self.depth.bias_sigma = 0.0;
        self.depth.warp_sigma = 0.0;
        self.depth.pixel_noise_sigma = 0.0;
        self.depth.edge_outlier_fraction = 0.0;
        self
    }

    fn validate(&self) -> Result<(), SynthError> {
        let bad = |m: String| {
            Err(SynthError::Profile {
                source_name: self.name.clone(),
                message: m,
            })
        };
        let sigmas = [
            ("chunk.scale_sigma", self.chunk.scale_sigma),
            ("chunk.yaw_sigma_deg", self.chunk.yaw_sigma_deg),
            ("chunk.tilt_sigma_deg", self.chunk.tilt_sigma_deg),
            ("chunk.translation_sigma_m", self.chunk.translation_sigma_m),
            ("deformation.bow_sigma", self.deformation.bow_sigma),
            (
                "deformation.scale_drift_sigma",
                self.deformation.scale_drift_sigma,
            ),
            ("view.centre_sigma_m", self.view.centre_sigma_m),
            ("view.rotation_sigma_deg", self.view.rotation_sigma_deg),
            ("view.focal_sigma", self.view.focal_sigma),
            ("depth.bias_sigma", self.depth.bias_sigma),
            ("depth.warp_sigma", self.depth.warp_sigma),
            ("depth.pixel_noise_sigma", self.depth.pixel_noise_sigma),
            ("depth.outlier_sigma", self.depth.outlier_sigma),
            (
                "free_frame.translation_sigma",
                self.free_frame.translation_sigma,
            ),
            ("timing.seconds_per_chunk", self.timing.seconds_per_chunk),
        ];
        for (key, v) in sigmas {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("{key} = {v}: must be a finite number ≥ 0"));
            }
        }
        if self.max_views == 0 {
            return bad("max_views must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.depth.edge_outlier_fraction)
            || !(0.0..=1.0).contains(&self.depth_prior.shrink)
        {
            return bad(
                "depth.edge_outlier_fraction and depth_prior.shrink must be in [0, 1]".into(),
            );
        }
        let positive = |x: f64| x > 0.0;
        if !positive(self.depth.edge_threshold) || !positive(self.confidence.error_scale) {
            return bad("depth.edge_threshold and confidence.error_scale must be > 0".into());
        }
        let ff = &self.free_frame;
        if !(ff.scale_min > 0.0 && ff.scale_max >= ff.scale_min && ff.scale_max.is_finite()) {
            return bad(format!(
                "free_frame scale range [{}, {}] must satisfy 0 < min ≤ max",
                ff.scale_min, ff.scale_max
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_profiles_parse_with_the_documented_defaults() {
        let a = Profile::anchored();
        assert_eq!(a.output_frame, FrameKind::World);
        assert_eq!(
            (
                a.chunk.scale_sigma,
                a.chunk.yaw_sigma_deg,
                a.chunk.tilt_sigma_deg,
                a.chunk.translation_sigma_m
            ),
            (0.01, 0.5, 0.05, 0.3)
        );
        assert_eq!(
            (a.view.centre_sigma_m, a.view.rotation_sigma_deg),
            (0.1, 0.1)
        );
        assert_eq!(
            (a.depth.bias_sigma, a.depth.pixel_noise_sigma),
            (0.01, 0.003)
        );
        let f = Profile::free();
        assert_eq!(f.output_frame, FrameKind::Arbitrary);
        assert_eq!((f.free_frame.scale_min, f.free_frame.scale_max), (0.2, 5.0));
        assert!(
            f.view.centre_sigma_m > a.view.centre_sigma_m
                && f.deformation.bow_sigma > a.deformation.bow_sigma
        );
    }

    #[test]
    fn user_file_overrides_a_base_and_typos_are_refused() {
        let p = Profile::from_toml_str("base = \"free\"\n[view]\ncentre_sigma_m = 0.7\n", "mine")
            .unwrap();
        assert_eq!(p.view.centre_sigma_m, 0.7);
        assert_eq!(p.output_frame, FrameKind::Arbitrary);
        assert_eq!(
            p.view.rotation_sigma_deg,
            Profile::free().view.rotation_sigma_deg
        );
        assert_eq!(p.name, "mine");
        let err = Profile::from_toml_str("[view]\ncentre_sigma = 0.7\n", "typo")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("typo") && err.contains("centre_sigma"),
            "{err}"
        );
        let err = Profile::from_toml_str("[depth]\nbias_sigma = -1.0\n", "neg")
            .unwrap_err()
            .to_string();
        assert!(err.contains("depth.bias_sigma"), "{err}");
        assert!(Profile::from_toml_str("base = \"other\"\n", "b").is_err());
        let err = Profile::load("bogus").unwrap_err().to_string();
        assert!(err.contains("`anchored`, `free`"), "{err}");
        assert!(Profile::load("/nonexistent/profile.toml").is_err());
    }
}
