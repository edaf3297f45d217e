//! The `Scene`: every image of a survey with its priors, optional ground truth and the problems
//! found while reading it, georeferenced to a local ENU frame.
//!
//! Sources, in order of precedence for each quantity:
//! `priors.csv` > EXIF/XMP of the image > `cams/` (benchmark cameras double as priors).

use geoff3d_core::{Geodetic, Mat3, Pinhole, Se3, Vec3};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The frame all positions of a scene are in.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Frame {
    /// Local east-north-up about a geodetic origin (WGS84).
    Enu { origin: Geodetic },
    /// A metric Z-up frame without a known place on the globe (benchmark `cams/`).
    Local,
}

impl Frame {
    pub fn origin(&self) -> Option<Geodetic> {
        match self {
            Frame::Enu { origin } => Some(*origin),
            Frame::Local => None,
        }
    }
}

/// Where a view's intrinsics came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IntrinsicsSource {
    PriorsCsv,
    CamsFile,
    /// DJI `CalibratedFocalLength` / `CalibratedOpticalCenter{X,Y}`.
    XmpCalibration,
    /// EXIF focal length with the sensor size (focal-plane resolution).
    ExifSensor,
    /// EXIF 35 mm-equivalent focal length.
    Exif35mm,
    Unknown,
}

/// What the altitude of a geodetic position prior is measured from (reported, SPEC-SLRF §0).
/// Vendors disagree: EXIF says "above sea level", but RTK drones write ellipsoidal heights and
/// consumer drones a barometric altitude, so the label comes from a vendor rule
/// ([`crate::image_meta`]) and is `Unknown` where no rule applies — never assumed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AltitudeKind {
    /// Height above the WGS84 ellipsoid (priors.csv `alt`; DJI with its RTK module).
    Ellipsoidal,
    /// Above mean sea level (orthometric, on a geoid), where the source says so.
    Amsl,
    /// Barometric altitude (DJI without RTK): the take-off point's nominal height plus the
    /// barometer's climb; not a geodetic datum, and it drifts with the air pressure.
    Barometric,
    /// EXIF GPS altitude of a camera without a known convention: nominally above sea level,
    /// but the vertical datum is not stated.
    Unknown,
    /// Local metres (priors.csv x, y, z or cams/).
    Local,
}

impl AltitudeKind {
    /// Whether the value is a height on the globe (a datum is known).
    pub fn is_geodetic(self) -> bool {
        matches!(self, AltitudeKind::Ellipsoidal | AltitudeKind::Amsl)
    }
}

/// One image of the survey.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct View {
    pub name: String,
    /// Absent for a plan-only scene (priors.csv with sizes and intrinsics, no image files).
    pub image_path: Option<PathBuf>,
    /// Real pixel size (decoded, not EXIF tags); 0 when unknown.
    pub width: u32,
    pub height: u32,
    /// Camera centre prior in the scene frame (m).
    pub translation_prior: Option<Vec3>,
    /// Geodetic position the prior came from, when there was one.
    pub geodetic: Option<Geodetic>,
    pub altitude_kind: Option<AltitudeKind>,
    /// Camera-to-world rotation prior (OpenCV camera axes).
    pub rotation_prior: Option<Mat3>,
    /// Intrinsics at the real pixel size.
    pub intrinsics: Option<Pinhole>,
    pub intrinsics_source: IntrinsicsSource,
    /// Height of the camera above the ground (DJI RelativeAltitude, senseFly height above
    /// ground, priors.csv `rel_alt`).
    pub height_above_ground: Option<f64>,
    pub depth_path: Option<PathBuf>,
    /// Ground-truth camera-to-world pose (benchmark `cams/`).
    pub gt_c2w: Option<Se3>,
    /// Capture time as written in EXIF (`YYYY:MM:DD HH:MM:SS`), for ordering.
    pub capture_time: Option<String>,
    /// Non-fatal problems found while reading this view.
    pub problems: Vec<String>,
    /// Why the view is excluded; `None` = used.
    pub excluded: Option<String>,
}

impl View {
    pub fn new(name: impl Into<String>) -> Self {
        View {
            name: name.into(),
            image_path: None,
            width: 0,
            height: 0,
            translation_prior: None,
            geodetic: None,
            altitude_kind: None,
            rotation_prior: None,
            intrinsics: None,
            intrinsics_source: IntrinsicsSource::Unknown,
            height_above_ground: None,
            depth_path: None,
            gt_c2w: None,
            capture_time: None,
            problems: Vec::new(),
            excluded: None,
        }
    }

    pub fn is_used(&self) -> bool {
        self.excluded.is_none()
    }

    pub fn exclude(&mut self, reason: impl Into<String>) {
        if self.excluded.is_none() {
            self.excluded = Some(reason.into());
        }
    }
}

/// `scene.json`: metadata of a scene directory. Every field is optional.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct SceneMeta {
    /// Geodetic origin of the local ENU frame the `cams/` and priors are in.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub origin: Option<Geodetic>,
    /// Ground height in the scene frame (m), for prior-plane footprints.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ground_height: Option<f64>,
    /// True for generated scenes (geoff3d synth).
    #[serde(default)]
    pub simulated: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generator: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generator_version: Option<String>,
    /// Anything else a producer wants to record.
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// What kind of directory the scene was read from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SceneKind {
    /// `images/` (+ optional `cams/`, `depth/`, `priors.csv`, `scene.json`).
    Benchmark,
    /// A bare folder of drone JPEGs (priors from EXIF/XMP).
    JpegFolder,
    /// Only `priors.csv` (planning before the images exist).
    PriorsOnly,
}

/// A survey, views in acquisition order (natural sort of names).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Scene {
    pub root: PathBuf,
    pub kind: SceneKind,
    pub frame: Frame,
    pub meta: SceneMeta,
    pub views: Vec<View>,
    /// Scene-level notes (assumptions made, sources used).
    pub notes: Vec<String>,
    /// Problems a user must look at (altitude drift, outliers): printed loudly.
    #[serde(default)]
    pub warnings: Vec<String>,
}

impl Scene {
    pub fn used_views(&self) -> impl Iterator<Item = (usize, &View)> {
        self.views.iter().enumerate().filter(|(_, v)| v.is_used())
    }

    pub fn n_used(&self) -> usize {
        self.views.iter().filter(|v| v.is_used()).count()
    }

    pub fn view_by_name(&self, name: &str) -> Option<&View> {
        self.views.iter().find(|v| v.name == name)
    }
}

pub use crate::scene_load::{
    load_scene, load_scene_with, AltitudeFrom, LoadOptions, MIN_IMAGE_SIDE,
};
