//! Placeholder: filled in by the planner work (issue 3).

/// Arguments of this subcommand.
#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn execute(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("this subcommand is not built yet")
}
