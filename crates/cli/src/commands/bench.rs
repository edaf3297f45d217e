use clap::Subcommand;
#[derive(Subcommand)]
pub enum BenchCommand {
    /// Plan timing.
    Plan,
}
pub fn run(_cmd: BenchCommand) -> anyhow::Result<()> {
    anyhow::bail!("bench: being written")
}
