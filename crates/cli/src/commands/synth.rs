//! `geoff3d synth`: generate a simulated UAV scene (images, ground-truth cameras and depth,
//! scene.json marked `"simulated": true`).

use anyhow::Context as _;
use clap::Args;
use geoff3d_synth::scene_writer::WrittenScene;
use geoff3d_synth::{generate_scene, Preset, SynthOptions};
use std::path::Path;
use std::path::PathBuf;

#[derive(Args)]
pub struct SynthArgs {
    /// Survey pattern: `block` (multi-strip lawnmower) or `corridor` (long line).
    #[arg(long)]
    pub preset: String,
    /// Seed of every random choice (same seed ⇒ byte-identical scene).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Exact number of views (default: 250 for block, 600 for corridor).
    #[arg(long)]
    pub views: Option<usize>,
    /// Image width in pixels.
    #[arg(long, default_value_t = 518)]
    pub width: u32,
    /// Image height in pixels.
    #[arg(long, default_value_t = 392)]
    pub height: u32,
    /// Gimbal pitch in degrees, −90 = nadir (default: −90 for block, −60 for corridor).
    #[arg(long, allow_hyphen_values = true)]
    pub pitch: Option<f64>,
    /// Output scene directory.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: SynthArgs) -> anyhow::Result<()> {
    let preset = Preset::parse(&args.preset)?;
    let mut options = SynthOptions::new(preset, args.seed);
    options.views = args.views;
    options.width = args.width;
    options.height = args.height;
    options.pitch_deg = args.pitch;
    let started = std::time::Instant::now();
    let written = generate_with_progress(&options, &args.out)?;
    let secs = started.elapsed().as_secs_f64();
    let n = written.names.len();
    println!(
        "simulated {} scene: {n} views at {}×{} in {secs:.1} s ({:.1} views/s) → {}",
        preset.name(),
        options.width,
        options.height,
        n as f64 / secs.max(1e-9),
        args.out.display()
    );
    Ok(())
}

/// Render a scene with a progress bar.
pub fn generate_with_progress(options: &SynthOptions, out: &Path) -> anyhow::Result<WrittenScene> {
    let stage = crate::progress::Stage::new("rendering", "views", 0);
    let total = std::sync::atomic::AtomicU64::new(0);
    let done = std::sync::atomic::AtomicU64::new(0);
    use std::sync::atomic::Ordering::Relaxed;
    let written = generate_scene(options, out, &|n| total.store(n as u64, Relaxed), &|| {
        stage.update(done.fetch_add(1, Relaxed) + 1, total.load(Relaxed))
    })
    .with_context(|| {
        format!(
            "generating the {} scene into {}",
            options.preset.name(),
            out.display()
        )
    })?;
    stage.finish();
    Ok(written)
}
