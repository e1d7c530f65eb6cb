//! `wam` / `wam ui`: the terminal workstation with the browser viewer beside it, and
//! `wam serve`: the viewer alone.

use crate::use_cmd::{session, LibraryArgs, ModelArgs};
use anyhow::{bail, Result};
use clap::Args;
use std::io::IsTerminal;
use std::net::IpAddr;
use std::sync::Arc;
use wam_core::workstation::Workstation;

/// Where the browser viewer listens.
#[derive(Args, Debug, Clone)]
pub struct ViewerArgs {
    /// Address to serve the viewer on; anything but loopback requires the token wam prints.
    #[arg(long, default_value = "127.0.0.1")]
    host: IpAddr,
    /// Port (0: a free one).
    #[arg(long, default_value_t = 0)]
    port: u16,
}

impl Default for ViewerArgs {
    fn default() -> Self {
        ViewerArgs { host: IpAddr::from([127, 0, 0, 1]), port: 0 }
    }
}

impl ViewerArgs {
    fn start(&self, ws: Arc<Workstation>) -> Result<wam_web::Viewer> {
        let token = (!self.host.is_loopback()).then(|| {
            use rand::Rng;
            let mut rng = rand::thread_rng();
            (0..16).map(|_| format!("{:x}", rng.gen_range(0..16u8))).collect::<String>()
        });
        Ok(wam_web::serve(ws, wam_web::ServeOptions { host: self.host, port: self.port, token, ..Default::default() })?)
    }
}

/// What the interactive views share: the model, the library, the viewer, demos to load.
#[derive(Args, Debug, Default)]
pub struct SessionArgs {
    #[command(flatten)]
    model: ModelArgs,
    #[command(flatten)]
    library: LibraryArgs,
    #[command(flatten)]
    viewer: ViewerArgs,
    #[command(flatten)]
    rerun: crate::rerun_log::RerunArgs,
    /// Human videos to load at start.
    #[arg(long)]
    demo: Vec<std::path::PathBuf>,
}

/// Open the terminal workstation and the browser viewer (what `wam` alone does).
///
/// Example: `wam ui --library ~/memories --demo human.mp4`
#[derive(Args, Debug, Default)]
pub struct UiArgs {
    #[command(flatten)]
    session: SessionArgs,
    /// Do not start the browser viewer.
    #[arg(long)]
    no_viewer: bool,
}

impl SessionArgs {
    fn open(&self) -> Result<Arc<Workstation>> {
        eprintln!("loading the model…");
        let ws = session(&self.model, &self.library, |_| {})?;
        for d in &self.demo {
            ws.load_video(d)?;
        }
        Ok(Arc::new(ws))
    }
}

pub fn ui(a: UiArgs) -> Result<()> {
    if !std::io::stdout().is_terminal() || !std::io::stdin().is_terminal() {
        bail!("the workstation needs an interactive terminal; `wam serve` runs the browser viewer alone, and the subcommands script everything (wam --help)");
    }
    let s = &a.session;
    let ws = s.open()?;
    let log = s.rerun.start(&ws)?;
    let viewer = if a.no_viewer { None } else { Some(s.viewer.start(ws.clone())?) };
    if let Some(v) = &viewer {
        println!("browser viewer: {}", v.url);
    }
    wam_ui::term::run(ws, viewer.as_ref().map(|v| v.url.clone()))?;
    if let Some(v) = &viewer {
        println!("the viewer at {} has stopped", v.url);
    }
    crate::use_cmd::finish_log(log, &s.rerun)
}

/// Serve the browser viewer alone (no terminal UI): the simulated robot, live, in a browser.
///
/// Example: `wam serve --port 8080 --demo human.mp4`, or `wam serve --dataset data/paired/robot --episode 3`
/// to replay a recorded episode.
#[derive(Args, Debug)]
pub struct ServeArgs {
    #[command(flatten)]
    session: SessionArgs,
    /// A LeRobot dataset (from `wam datagen`) whose robot episode to replay in the viewer.
    #[arg(long)]
    dataset: Option<std::path::PathBuf>,
    /// The episode of --dataset.
    #[arg(long, default_value_t = 0)]
    episode: usize,
}

pub fn serve(a: ServeArgs) -> Result<()> {
    let replayed = match &a.dataset {
        Some(d) => {
            let ds = wam_core::data::lerobot::Dataset::open(d)?;
            let r = wam_core::data::replay::replay_episode(&ds, a.episode)?;
            println!(
                "replaying {} episode {}: {} / {} / {} seed {}, {} steps (replayed state within {:.1e} of the recorded one, progress {:.2})",
                d.display(),
                a.episode,
                r.spec.task,
                r.spec.task.variants()[r.variant],
                r.spec.setting,
                r.spec.seed,
                r.poses.len(),
                r.max_state_error,
                r.score.progress
            );
            Some(r)
        }
        None => None,
    };
    let ws = a.session.open()?;
    let log = a.session.rerun.start(&ws)?;
    let viewer = a.session.viewer.start(ws)?;
    if let Some(r) = replayed {
        viewer.play_episode(r).map_err(anyhow::Error::msg)?;
    }
    // Whoever started us may stop reading stdout (a script that only wanted the URL): a
    // closed pipe is no reason to stop serving.
    use std::io::Write;
    let mut out = std::io::stdout();
    let _ = writeln!(out, "browser viewer: {}\n(Ctrl-C stops it)", viewer.url);
    let _ = out.flush();
    // Serves until killed (Ctrl-C); a Rerun log is flushed as events arrive.
    let _keep = log;
    loop {
        std::thread::park();
    }
}
