//! The robot this binary runs on: its board config, and whether a bundle fits it.
//!
//! This layer sits above both the devices and the model: [`BoardConfig`] gathers each
//! device's section (`[serial]`, `[arm]`, `[camera]`, `[buttons]`) with `[control]` and
//! `[store]`, and [`fit::check`] compares a bundle's manifest with it (same joints, one
//! task button per task, pulse mappings that reach into the servo limits). Neither the
//! model nor any device imports this module.

mod config;
pub mod fit;

pub use config::{BoardConfig, ConfigError, ControlConfig, StoreConfig};
pub use fit::CompatError;
