//! The subcommands of the `armpilot` binary, one module per group (`src/main.rs` only
//! parses the command line and dispatches here).

pub mod camera;
pub mod model;
pub mod run;
pub mod servo;
#[cfg(feature = "sim")]
pub mod sim;
pub mod store;
