//! `armpilot`: the command line. Each subcommand lives in `armpilot::cli`.

use clap::{Parser, Subcommand};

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
    /// Run the whole loop on the simulated board (bundled model, scripted presses); writes a contact sheet.
    Sim(armpilot::cli::sim::SimArgs),
    /// Run the robot: board config, bundle, real devices, buttons pick the task (the systemd service).
    Run(armpilot::cli::run::RunArgs),
    /// Validate a model bundle and replay its golden vectors (exit 1 on any mismatch).
    Check(armpilot::cli::model::CheckArgs),
    /// Latency of the encoder, a controller step and a policy tick; allocations per tick.
    Bench(armpilot::cli::model::BenchArgs),
    /// Install a model bundle (directory, tar file, or `-` for a tar on stdin), validate it and make it current.
    Install(armpilot::cli::store::InstallArgs),
    /// Make the previous (or a named installed) bundle current again.
    Rollback(armpilot::cli::store::RollbackArgs),
    /// Show current/previous bundles, installed versions, and what the service has loaded.
    Status(armpilot::cli::store::StatusArgs),
    /// Remove old installed bundles (never current or previous).
    Gc(armpilot::cli::store::GcArgs),
    /// Sign a bundle directory's manifest with an ed25519 secret key (writes manifest.sig).
    Sign(armpilot::cli::store::SignArgs),
    /// Make an ed25519 key pair for signing bundles.
    Keygen(armpilot::cli::store::KeygenArgs),
    /// Bring-up of the arm: jog a joint, home, release, query the SSC-32U.
    Servo(armpilot::cli::servo::ServoArgs),
    /// Camera bring-up: `snapshot OUT.png` saves the raw frame and the network's view, for aiming.
    Camera(armpilot::cli::camera::CameraArgs),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    armpilot::logger::init(cli.log.parse().unwrap_or(log::LevelFilter::Info));
    match cli.command {
        Command::Sim(a) => armpilot::cli::sim::run(a),
        Command::Run(a) => armpilot::cli::run::run(a),
        Command::Check(a) => armpilot::cli::model::check(a),
        Command::Bench(a) => armpilot::cli::model::bench(a),
        Command::Install(a) => armpilot::cli::store::install(a),
        Command::Rollback(a) => armpilot::cli::store::rollback(a),
        Command::Status(a) => armpilot::cli::store::status(a),
        Command::Gc(a) => armpilot::cli::store::gc(a),
        Command::Sign(a) => armpilot::cli::store::sign(a),
        Command::Keygen(a) => armpilot::cli::store::keygen(a),
        Command::Servo(a) => armpilot::cli::servo::run(a),
        Command::Camera(a) => armpilot::cli::camera::run(a),
    }
}
