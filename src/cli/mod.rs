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
