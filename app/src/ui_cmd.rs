//! `wam` / `wam ui`: the terminal workstation.

use crate::use_cmd::{session, LibraryArgs, ModelArgs};
use anyhow::{bail, Result};
use clap::Args;
use std::io::IsTerminal;

/// Open the terminal workstation (what `wam` alone does).
///
/// Example: `wam ui --library ~/memories --demo human.mp4`
#[derive(Args, Debug, Default)]
pub struct UiArgs {
    #[command(flatten)]
    model: ModelArgs,
    #[command(flatten)]
    library: LibraryArgs,
    /// Human videos to load at start.
    #[arg(long)]
    demo: Vec<std::path::PathBuf>,
}

impl Default for ModelArgs {
    fn default() -> Self {
        ModelArgs { model: None, ae: None, frame_stride: 4 }
    }
}

pub fn ui(a: UiArgs) -> Result<()> {
    if !std::io::stdout().is_terminal() || !std::io::stdin().is_terminal() {
        bail!("the workstation needs an interactive terminal; for scripts use the subcommands (wam --help)");
    }
    eprintln!("loading the model…");
    let ws = session(&a.model, &a.library, |_| {})?;
    for d in &a.demo {
        ws.load_video(d)?;
    }
    wam_ui::term::run(ws, None)?;
    Ok(())
}
