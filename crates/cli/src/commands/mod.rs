//! One module per subcommand.

pub mod bench;
pub mod bench_slrf;
pub mod demo;
pub mod eval;
pub mod plan;
pub mod reconstruct;
pub mod synth;
pub mod weights;
