use clap::Args;
#[derive(Args)]
pub struct PlanArgs {
    pub scene: std::path::PathBuf,
}
pub fn run(_args: PlanArgs) -> anyhow::Result<()> {
    anyhow::bail!("plan: being written")
}
