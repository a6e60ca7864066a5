//! armpilot: the on-robot runtime for learned visuomotor manipulation on an AL5D arm.
//!
//! Camera → VAE encoder → layer-normalised LSTM with a mixture-density head, one joint at a
//! time → safety stage → SSC-32U. See README.md for operators; each module's docs are its
//! maintainer's manual.
//!
//! - [`model`]: model bundles (manifest, hashes, ONNX through tract, golden vectors).
//! - [`policy`]: one control tick of the network: encode, J autoregressive steps, sampling.
//! - [`servo`], [`camera`], [`buttons`], [`clock`]: the devices, each a trait with a real
//!   and a simulated backend.
//! - [`runtime`]: the control loop and its task state machine.
//! - [`sim`]: the simulated board (AL5D kinematics and a rendered camera).
//! - [`store`]: installed bundles, atomic activation, rollback.

pub mod alloc_probe;
pub mod buttons;
pub mod camera;
pub mod cli;
pub mod clock;
pub mod config;
pub mod logger;
pub mod model;
pub mod policy;
pub mod runtime;
pub mod servo;
pub mod sim;
pub mod store;
