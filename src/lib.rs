//! armpilot: the on-robot runtime for learned visuomotor manipulation on an AL5D arm.
//!
//! Camera → VAE encoder → layer-normalised LSTM with a mixture-density head, one joint at a
//! time → safety stage → SSC-32U. See README.md for operators; each module's docs are its
//! maintainer's manual, and `docs/architecture.md` maps the layers.
//!
//! Dependencies point one way, bottom to top (`tests/layering.rs` checks it):
//!
//! - [`clock`], [`field`], [`frame`], [`alloc_probe`], [`rng`]: small shared types (time,
//!   a config field error, camera frames and pixel conversions, the allocation probe, the
//!   seeded generator of the sampler and the simulator).
//! - The model layer — [`model`] (manifest, bundle files, signatures, ONNX through tract,
//!   golden vectors, the image contract) and [`policy`] (one tick of the network) — knows
//!   no device, board config or button.
//! - The devices — [`camera`], [`servo`], [`buttons`], [`teleop`] (the operator's input
//!   device, through the inverse kinematics) — each a trait with a real and a
//!   simulated backend; they know no model. [`sim`] (cargo feature `sim`) is the
//!   simulated board.
//! - [`board`]: the board config and whether a bundle fits it (above both); [`dataset`]:
//!   the demonstration format (episodes of images and commanded pulses), which knows the
//!   arm's joints but no model.
//! - [`pipeline`]: the one way a bundle is made ready to run on this board.
//! - [`store`] (installed bundles) and [`runtime`] (the control loop) on top, and [`eval`]
//!   (closed-loop episodes of the paper's tasks on the simulated board; feature `sim`),
//!   [`record`] (demonstrations into a dataset);
//!   the binary's command line (`src/cli`) above everything.
#![warn(missing_docs)]

pub mod alloc_probe;
pub mod board;
pub mod buttons;
pub mod camera;
pub mod clock;
pub mod dataset;
#[cfg(feature = "sim")]
pub mod eval;
pub mod field;
pub mod frame;
pub mod model;
pub mod pipeline;
pub mod policy;
pub mod record;
pub mod rng;
pub mod runtime;
pub mod servo;
#[cfg(feature = "sim")]
pub mod sim;
pub mod store;
pub mod teleop;
