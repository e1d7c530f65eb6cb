//! `wam bench`: speed on this machine.
use anyhow::Result;
use clap::Subcommand;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Simulator steps/s, rendered frames/s and datagen episodes/minute.
    Sim,
}

pub fn run(_c: BenchCommand) -> Result<()> {
    anyhow::bail!("not yet")
}
