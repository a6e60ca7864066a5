//! `armpilot replay EPISODE [--bundle DIR]`: run the policy again on a flight-recorder
//! episode (see `runtime::replay`); exit 1 with the first tick that differs.

use anyhow::{Result, bail};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// The episode directory the flight recorder wrote (`<recorder.dir>/episodes/NNNNNN`).
    pub episode: PathBuf,
    /// Replay with this bundle instead of the recorded one.
    #[arg(long)]
    pub bundle: Option<PathBuf>,
}

pub fn replay(a: ReplayArgs) -> Result<()> {
    let r = armpilot::runtime::replay::replay(&a.episode, a.bundle.as_deref())?;
    match &r.divergence {
        None => {
            println!(
                "replayed {} ticks ({}) with {}: every sample matches the recording bit for bit",
                r.ticks,
                r.reason,
                r.bundle.display()
            );
            Ok(())
        }
        Some(d) => {
            println!(
                "replayed {} ticks ({}) with {}: DIVERGES at tick {}: {}",
                r.ticks,
                r.reason,
                r.bundle.display(),
                d.tick,
                d.what
            );
            bail!("the replay differs from the recording at tick {}", d.tick)
        }
    }
}
