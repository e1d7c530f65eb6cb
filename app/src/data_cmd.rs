//! `wam datagen`, `wam data inspect`.
use anyhow::Result;
use clap::{Args, Subcommand};

#[derive(Args, Debug)]
pub struct DatagenArgs {}

#[derive(Subcommand)]
pub enum DataCommand {
    /// Summarise a dataset.
    Inspect,
}

pub fn datagen(_a: DatagenArgs) -> Result<()> {
    anyhow::bail!("not yet")
}
pub fn run(_c: DataCommand) -> Result<()> {
    anyhow::bail!("not yet")
}
