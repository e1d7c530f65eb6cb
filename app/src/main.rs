//! `wam`: the WAM-TTT workstation and its tools, one subcommand per verb.

mod bench;
mod bench_model;
mod data_cmd;
mod eval_cmd;
mod memory_cmd;
mod model_cmd;
mod rerun_log;
mod sim_cmd;
mod ui_cmd;
mod use_cmd;

use anyhow::Result;
use clap::{Parser, Subcommand};

/// The WAM-TTT workstation: steer a robot by showing it human videos.
///
/// `wam` alone opens the terminal workstation on the built-in simulated world and the shipped
/// model: load or record a human video, adapt a skill memory, preview, roll out, save. Every
/// subcommand works on the same world (MuJoCo tabletop, bimanual robot, human hand avatar).
/// Run `wam <command> --help` for each command's options and an example.
#[derive(Parser)]
#[command(name = "wam", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    Ui(ui_cmd::UiArgs),
    Serve(ui_cmd::ServeArgs),
    Render(sim_cmd::RenderArgs),
    Demo(sim_cmd::DemoArgs),
    Gallery(sim_cmd::GalleryArgs),
    /// List the tasks, their variants and instructions.
    Tasks,
    Datagen(data_cmd::DatagenArgs),
    TrainAe(model_cmd::TrainAeArgs),
    Pretrain(model_cmd::PretrainArgs),
    MetaTrain(model_cmd::MetaTrainArgs),
    OpenLoop(model_cmd::OpenLoopArgs),
    TrainBaseline(model_cmd::TrainBaselineArgs),
    Adapt(use_cmd::AdaptArgs),
    Imagine(use_cmd::ImagineArgs),
    Rollout(use_cmd::RolloutArgs),
    Eval(eval_cmd::EvalArgs),
    Dagger(eval_cmd::DaggerArgs),
    #[command(subcommand)]
    Memory(memory_cmd::MemoryCommand),
    /// Inspect datasets.
    #[command(subcommand)]
    Data(data_cmd::DataCommand),
    /// Measure speed on this machine.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
}

fn main() -> std::process::ExitCode {
    wam_core::model::tune_candle_env();
    tracing_subscriber::fmt().with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into())).with_writer(std::io::stderr).init();
    // A user's mistake gets the message and its causes, never a stack trace (even with
    // RUST_BACKTRACE set, which anyhow would honour).
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            if let Some(hint) = flag_hint(&e) {
                eprintln!("hint: {hint}");
            }
            std::process::ExitCode::FAILURE
        }
    }
}

/// The command-line way out of an error that core words for any front end.
fn flag_hint(e: &anyhow::Error) -> Option<&'static str> {
    use wam_core::memory::MemoryError;
    use wam_core::workstation::WorkstationError;
    let exists = |m: &MemoryError| matches!(m, MemoryError::Exists(_) | MemoryError::FileExists(_));
    e.chain().find_map(|c| {
        if c.downcast_ref::<MemoryError>().is_some_and(exists) || matches!(c.downcast_ref::<WorkstationError>(), Some(WorkstationError::Memory(m)) if exists(m)) {
            Some("pass --force to replace it")
        } else if matches!(c.downcast_ref::<wam_core::data::DataError>(), Some(wam_core::data::DataError::Exists(_))) {
            Some("choose another --out")
        } else if matches!(c.downcast_ref::<WorkstationError>(), Some(WorkstationError::Model(m)) if m.contains("trained on autoencoder")) {
            Some("pass the matching autoencoder with --ae")
        } else {
            None
        }
    })
}

fn run(cli: Cli) -> Result<()> {
    use wam_core::model::on_compute_pool;
    let Some(command) = cli.command else { return ui_cmd::ui(ui_cmd::UiArgs::default()) };
    match command {
        Command::Ui(a) => ui_cmd::ui(a),
        Command::Serve(a) => ui_cmd::serve(a),
        Command::Render(a) => sim_cmd::render(a),
        Command::Demo(a) => sim_cmd::demo(a),
        Command::Gallery(a) => sim_cmd::gallery(a),
        Command::Tasks => sim_cmd::tasks(),
        Command::Datagen(a) => data_cmd::datagen(a),
        Command::Data(c) => data_cmd::run(c),
        Command::TrainAe(a) => on_compute_pool(|| model_cmd::train_ae(a)),
        Command::Pretrain(a) => on_compute_pool(|| model_cmd::pretrain(a)),
        Command::MetaTrain(a) => on_compute_pool(|| model_cmd::meta_train(a)),
        Command::OpenLoop(a) => model_cmd::open_loop(a),
        Command::Dagger(a) => on_compute_pool(|| eval_cmd::dagger(a)),
        Command::TrainBaseline(a) => on_compute_pool(|| model_cmd::train_baseline(a)),
        Command::Adapt(a) => use_cmd::adapt(a),
        Command::Imagine(a) => use_cmd::imagine(a),
        Command::Rollout(a) => use_cmd::rollout(a),
        Command::Eval(a) => eval_cmd::eval(a),
        Command::Memory(c) => memory_cmd::run(c),
        Command::Bench(c) => bench::run(c),
    }
}
