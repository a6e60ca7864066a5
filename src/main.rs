//! `armpilot`: the command line. Each subcommand lives in `armpilot::cli`.

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "armpilot", version, about = "On-robot runtime for learned manipulation on an AL5D arm")]
struct Cli {
    /// Log level: error, warn, info, debug, trace.
    #[arg(long, global = true, default_value = "info")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    armpilot::logger::init(cli.log.parse().unwrap_or(log::LevelFilter::Info));
    match cli.command {}
}
