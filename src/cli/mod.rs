//! The subcommands of the `armpilot` binary, one module per group (`src/main.rs` only
//! parses the command line and dispatches here).

pub mod benchtick;
pub mod camera;
pub mod dataset;
#[cfg(feature = "sim")]
pub mod eval;
pub mod model;
#[cfg(feature = "sim")]
pub mod progress;
pub mod record;
#[cfg(feature = "sim")]
pub mod record_sim;
pub mod replay;
pub mod report;
pub mod run;
pub mod servo;
#[cfg(feature = "sim")]
pub mod sim;
#[cfg(feature = "sim")]
pub mod simbench;
#[cfg(feature = "sim")]
pub mod soak;
pub mod store;

/// When `main` began: the start of the "boot to first command" figure that `run` and
/// `sim` log once the arm has been sent its first (homing) command.
static STARTED: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();

/// Mark the process start (first thing in `main`).
pub fn mark_start() {
    let _ = STARTED.set(std::time::Instant::now());
}

/// Log how long the process took to be ready: bundle prepared (loaded, optimised, golden
/// replay, warm-up), devices open, the arm sent home.
pub fn log_ready(what: &str) {
    if let Some(t) = STARTED.get() {
        log::info!(
            "ready {:.0} ms after start ({what})",
            t.elapsed().as_secs_f64() * 1e3
        );
    }
}
