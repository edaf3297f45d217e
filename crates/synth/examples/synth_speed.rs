//! Rendering speed of the synthetic benchmark: generates a scene of each preset at the given
//! size into a temporary directory and prints views/s. Run with
//! `cargo run --release -p geoff3d-synth --example synth_speed -- [VIEWS] [WIDTH] [HEIGHT]`.

use geoff3d_synth::{generate_scene, Preset, SynthOptions};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let views: usize = args.first().map(|s| s.parse()).transpose()?.unwrap_or(300);
    let width: u32 = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(518);
    let height: u32 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(392);
    println!("| preset | views | size | threads | seconds | views/s |");
    println!("|---|---|---|---|---|---|");
    for preset in [Preset::Block, Preset::Corridor] {
        let dir = tempfile::tempdir()?;
        let mut opts = SynthOptions::new(preset, 1);
        opts.views = Some(views);
        opts.width = width;
        opts.height = height;
        let t = Instant::now();
        let written = generate_scene(&opts, dir.path(), &|_| {}, &|| {})?;
        let secs = t.elapsed().as_secs_f64();
        let n = written.names.len();
        println!(
            "| {} | {n} | {width}×{height} | {} | {secs:.1} | {:.1} |",
            preset.name(),
            rayon::current_num_threads(),
            n as f64 / secs
        );
    }
    Ok(())
}
