//! `armpilot`: the command line. Each subcommand lives in `cli` (the binary's own modules,
//! with the logger; the library has neither).

mod cli;
mod logger;

use clap::{Parser, Subcommand};

/// `armpilot bench` reports allocations per tick through this (feature `alloc-count`,
/// on by default, off in the robot's build).
#[cfg(feature = "alloc-count")]
#[global_allocator]
static ALLOC: armpilot::alloc_probe::CountingAlloc = armpilot::alloc_probe::CountingAlloc;

#[derive(Parser)]
#[command(
    name = "armpilot",
    version,
    about = "On-robot runtime for learned manipulation on an AL5D arm"
)]
struct Cli {
    /// Log level: error, warn, info, debug, trace.
    #[arg(long, global = true, default_value = "info")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// One episode of a task on the simulated board through the whole loop (bundled model); writes a contact sheet.
    #[cfg(feature = "sim")]
    Sim(cli::sim::SimArgs),
    /// Success rates of a policy (scripted or a bundle) on the paper's five tasks in the simulator.
    #[cfg(feature = "sim")]
    Eval(cli::eval::EvalArgs),
    /// Record demonstrations into a dataset: teleoperation on the robot (gamepad or keyboard), or `--sim`.
    Record(Box<cli::record::RecordArgs>),
    /// Run the policy again on a flight-recorder episode; exit 1 at the first tick that differs
    Replay(cli::replay::ReplayArgs),
    /// Inspect a dataset: `info DIR` (what it holds), `check DIR` (every step valid).
    Dataset(cli::dataset::DatasetArgs),
    /// Run the robot: board config, bundle, real devices, buttons pick the task (the systemd service).
    Run(cli::run::RunArgs),
    /// Validate a model bundle and replay its golden vectors (exit 1 on any mismatch).
    Check(cli::model::CheckArgs),
    /// Latency of the encoder, a controller step and a policy tick; allocations per tick; `--sim`: the simulator's speed.
    Bench(cli::model::BenchArgs),
    /// Install a model bundle (directory, tar file, or `-` for a tar on stdin), validate it and make it current.
    Install(cli::store::InstallArgs),
    /// Make the previous (or a named installed) bundle current again.
    Rollback(cli::store::RollbackArgs),
    /// Show current/previous bundles, installed versions, and what the service has loaded.
    Status(cli::store::StatusArgs),
    /// Remove old installed bundles (never current or previous).
    Gc(cli::store::GcArgs),
    /// Sign a bundle directory's manifest with an ed25519 secret key (writes manifest.sig).
    Sign(cli::store::SignArgs),
    /// Make an ed25519 key pair for signing bundles.
    Keygen(cli::store::KeygenArgs),
    /// Bring-up of the arm: jog a joint, home, release, query the SSC-32U.
    Servo(cli::servo::ServoArgs),
    /// Camera bring-up: `snapshot OUT.png` saves the raw frame and the network's view, for aiming.
    Camera(cli::camera::CameraArgs),
}

fn main() -> std::process::ExitCode {
    cli::mark_start();
    let cli = Cli::parse();
    logger::init(cli.log.parse().unwrap_or(log::LevelFilter::Info));
    match dispatch(cli.command) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprint!("{}", cli::report::render(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

fn dispatch(command: Command) -> anyhow::Result<()> {
    match command {
        #[cfg(feature = "sim")]
        Command::Sim(a) => cli::sim::run(a),
        #[cfg(feature = "sim")]
        Command::Eval(a) => cli::eval::run(a),
        Command::Record(a) => cli::record::record(*a),
        Command::Replay(a) => cli::replay::replay(a),
        Command::Dataset(a) => cli::dataset::dataset(a),
        Command::Run(a) => cli::run::run(a),
        Command::Check(a) => cli::model::check(a),
        Command::Bench(a) => cli::model::bench(a),
        Command::Install(a) => cli::store::install(a),
        Command::Rollback(a) => cli::store::rollback(a),
        Command::Status(a) => cli::store::status(a),
        Command::Gc(a) => cli::store::gc(a),
        Command::Sign(a) => cli::store::sign(a),
        Command::Keygen(a) => cli::store::keygen(a),
        Command::Servo(a) => cli::servo::run(a),
        Command::Camera(a) => cli::camera::run(a),
    }
}
