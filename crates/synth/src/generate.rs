//! From options to a generated scene in memory: preset layout, world sized to what the views
//! see, cameras placed at their height above the terrain.

use crate::error::SynthError;
use crate::layout::{self, BlockLayout, CorridorLayout};
use crate::world::{World, WorldSettings};
use geoff3d_core::{Geodetic, Pinhole, Se3, Vec3};

/// The survey pattern.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    /// Multi-strip lawnmower block.
    Block,
    /// Long near-collinear corridor.
    Corridor,
}

impl Preset {
    pub fn name(self) -> &'static str {
        match self {
            Preset::Block => "block",
            Preset::Corridor => "corridor",
        }
    }

    pub fn parse(s: &str) -> Result<Preset, SynthError> {
        match s {
            "block" => Ok(Preset::Block),
            "corridor" => Ok(Preset::Corridor),
            other => Err(SynthError::Option(format!(
                "unknown preset {other:?} (expected block or corridor)"
            ))),
        }
    }

    /// Default number of views.
    pub fn default_views(self) -> usize {
        match self {
            Preset::Block => 250,
            Preset::Corridor => 600,
        }
    }

    /// Default gimbal pitch: nadir blocks, forward-looking oblique corridors.
    pub fn default_pitch_deg(self) -> f64 {
        match self {
            Preset::Block => -90.0,
            Preset::Corridor => -60.0,
        }
    }

    /// Horizontal field of view of the preset's camera (degrees).
    pub fn hfov_deg(self) -> f64 {
        match self {
            Preset::Block => 70.0,
            Preset::Corridor => 65.0,
        }
    }

    /// A plausible geodetic origin: a suburb-and-fields area for the block, a line through
    /// the countryside for the corridor. Simulated places; no real data is implied.
    pub fn origin(self) -> Geodetic {
        match self {
            Preset::Block => Geodetic::new(47.3925, 8.4810, 430.0),
            Preset::Corridor => Geodetic::new(45.0330, 7.6120, 250.0),
        }
    }
}

/// What `geoff3d synth` was asked for.
#[derive(Clone, Debug)]
pub struct SynthOptions {
    pub preset: Preset,
    pub seed: u64,
    /// Exact number of views (default per preset).
    pub views: Option<usize>,
    pub width: u32,
    pub height: u32,
    /// Gimbal pitch in degrees (−90 = nadir); default per preset.
    pub pitch_deg: Option<f64>,
}

impl SynthOptions {
    pub fn new(preset: Preset, seed: u64) -> Self {
        SynthOptions {
            preset,
            seed,
            views: None,
            width: 518,
            height: 392,
            pitch_deg: None,
        }
    }

    fn validate(&self) -> Result<(), SynthError> {
        if self.width < 8 || self.height < 8 || self.width > 8192 || self.height > 8192 {
            return Err(SynthError::Option(format!(
                "image size {}×{} must be 8..8192 pixels per side",
                self.width, self.height
            )));
        }
        if let Some(n) = self.views {
            if !(2..=100_000).contains(&n) {
                return Err(SynthError::Option(format!(
                    "--views {n}: expected 2..100000"
                )));
            }
        }
        if let Some(p) = self.pitch_deg {
            if !(-90.0..=-20.0).contains(&p) {
                return Err(SynthError::Option(format!(
                    "--pitch {p}: expected −90 (nadir) to −20 degrees"
                )));
            }
        }
        Ok(())
    }
}

/// A generated scene in memory, ready to render and write.
pub struct SynthScene {
    pub options: SynthOptions,
    pub world: World,
    /// Ground-truth camera-to-world poses in acquisition order.
    pub poses: Vec<Se3>,
    /// Intrinsics of every view (one camera).
    pub intrinsics: Pinhole,
    pub origin: Geodetic,
    /// Median terrain height over the surveyed area (scene frame).
    pub ground_height: f64,
}

/// Height of the flight above the terrain's median (m).
const BLOCK_ALTITUDE: f64 = 100.0;
const CORRIDOR_ALTITUDE: f64 = 90.0;

/// Lay out the cameras, generate the world they see and place the cameras above it.
pub fn plan_scene(options: &SynthOptions) -> Result<SynthScene, SynthError> {
    options.validate()?;
    let preset = options.preset;
    let views = options.views.unwrap_or(preset.default_views());
    let pitch = options.pitch_deg.unwrap_or(preset.default_pitch_deg());
    let k = Pinhole::from_hfov_deg(preset.hfov_deg(), options.width, options.height);
    let planned = match preset {
        Preset::Block => layout::block(
            options.seed,
            &BlockLayout {
                views,
                altitude: BLOCK_ALTITUDE,
                forward_overlap: 0.75,
                side_overlap: 0.6,
                pitch_deg: pitch,
            },
            &k,
        ),
        Preset::Corridor => layout::corridor(
            options.seed,
            &CorridorLayout {
                views,
                altitude: CORRIDOR_ALTITUDE,
                spacing: 2.5,
                wiggle: 4.0,
                wiggle_wavelength: 600.0,
                altitude_drift: 5.0,
                pitch_deg: pitch,
            },
        ),
    };
    let (lo, hi) = layout::world_extent(&planned, &k, 60.0);
    let world = World::generate(options.seed, lo, hi, WorldSettings::default());
    // Flight altitude is constant above the ground reference (a survey flown at fixed height),
    // taken as the median terrain height under the flight lines.
    let (mut flo, mut fhi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for c in &planned {
        flo = [flo[0].min(c.xy[0]), flo[1].min(c.xy[1])];
        fhi = [fhi[0].max(c.xy[0]), fhi[1].max(c.xy[1])];
    }
    let pad = 50.0;
    let ground_height =
        world.median_ground([flo[0] - pad, flo[1] - pad], [fhi[0] + pad, fhi[1] + pad]);
    let poses = planned
        .iter()
        .map(|c| {
            Se3::new(
                c.rotation,
                Vec3::new(c.xy[0], c.xy[1], ground_height + c.height_above_ground),
            )
        })
        .collect();
    Ok(SynthScene {
        options: options.clone(),
        world,
        poses,
        intrinsics: k,
        origin: preset.origin(),
        ground_height,
    })
}
