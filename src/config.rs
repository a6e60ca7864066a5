//! The board config (`board/al5d.toml`): everything about this robot that is not the model.
//!
//! Read once at start-up with `deny_unknown_fields`, checked by [`BoardConfig::validate`],
//! and never re-read by the control loop. Each section's type lives with its device module.

use crate::buttons::ButtonsConfig;
use crate::camera::CameraConfig;
use crate::servo::{ArmConfig, SerialConfig};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardConfig {
    pub serial: SerialConfig,
    pub arm: ArmConfig,
    pub camera: CameraConfig,
    pub buttons: ButtonsConfig,
    pub control: ControlConfig,
    pub store: StoreConfig,
}

/// `[control]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlConfig {
    /// Tick rate; default: the model's `control.rate_hz` (the paper: 4 Hz).
    #[serde(default)]
    pub rate_hz: Option<f32>,
    /// Sampling bias b; default: the model's `mdn.default_bias`.
    #[serde(default)]
    pub bias: Option<f32>,
    /// Seed of the sampler's RNG (a run is reproducible).
    #[serde(default)]
    pub seed: u64,
    /// A task stops by itself after this long (the paper's demonstrations: 45–75 s).
    pub task_time_limit_s: f32,
    /// Period of the one-line latency summary in the log.
    #[serde(default = "default_stats_interval")]
    pub stats_interval_s: f32,
    /// The bundle to run when no store is used (`armpilot run --bundle` overrides).
    #[serde(default)]
    pub bundle: Option<PathBuf>,
}

fn default_stats_interval() -> f32 {
    10.0
}

/// `[store]`: where installed model bundles live (see `crate::store`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoreConfig {
    pub root: PathBuf,
    /// Hex ed25519 public keys; when any are listed, only bundles signed by one are accepted.
    #[serde(default)]
    pub trusted_keys: Vec<String>,
}

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("board config {path}: cannot read: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("board config {path}: {source}")]
    Parse {
        path: String,
        source: toml::de::Error,
    },
    #[error("board config {path}: field {field}: expected {expected}")]
    Field {
        path: String,
        field: String,
        expected: String,
    },
}

impl BoardConfig {
    /// Read, parse and validate `path`.
    pub fn load(path: &Path) -> Result<BoardConfig, ConfigError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: p.clone(),
            source,
        })?;
        Self::parse(&text, &p)
    }

    /// Parse and validate `text`; `path` is only used in errors.
    pub fn parse(text: &str, path: &str) -> Result<BoardConfig, ConfigError> {
        let cfg: BoardConfig = toml::from_str(text).map_err(|source| ConfigError::Parse {
            path: path.to_string(),
            source,
        })?;
        cfg.validate()
            .map_err(|(field, expected)| ConfigError::Field {
                path: path.to_string(),
                field,
                expected,
            })?;
        Ok(cfg)
    }

    fn validate(&self) -> Result<(), (String, String)> {
        self.serial.validate()?;
        self.arm.validate()?;
        self.camera.validate()?;
        self.buttons.validate(self.buttons.task_pins.len().max(1))?;
        let c = &self.control;
        if let Some(r) = c.rate_hz
            && !(r.is_finite() && r > 0.0 && r <= 100.0)
        {
            return Err(("control.rate_hz".into(), "a rate in (0, 100] Hz".into()));
        }
        if let Some(b) = c.bias
            && !(b.is_finite() && (0.0..=10.0).contains(&b))
        {
            return Err(("control.bias".into(), "a bias b in 0..=10".into()));
        }
        if !(c.task_time_limit_s.is_finite()
            && c.task_time_limit_s > 0.0
            && c.task_time_limit_s <= 86_400.0)
        {
            return Err((
                "control.task_time_limit_s".into(),
                "a time in (0, 86400] seconds".into(),
            ));
        }
        if !(c.stats_interval_s.is_finite()
            && c.stats_interval_s > 0.0
            && c.stats_interval_s <= 86_400.0)
        {
            return Err((
                "control.stats_interval_s".into(),
                "a time in (0, 86400] seconds".into(),
            ));
        }
        for (i, k) in self.store.trusted_keys.iter().enumerate() {
            if k.len() != 64 || !k.bytes().all(|b| b.is_ascii_hexdigit()) {
                return Err((
                    format!("store.trusted_keys[{i}]"),
                    "a 64-digit hex ed25519 public key".into(),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const AL5D: &str = include_str!("../board/al5d.toml");
    const SIM: &str = include_str!("../board/sim.toml");

    #[test]
    fn shipped_configs_parse() {
        let c = BoardConfig::parse(AL5D, "board/al5d.toml").unwrap();
        assert_eq!(c.arm.joints.len(), 6);
        assert_eq!(c.arm.joints[5].name, "gripper");
        BoardConfig::parse(SIM, "board/sim.toml").unwrap();
    }

    #[test]
    fn unknown_key_is_named() {
        let bad = AL5D.replace("[control]", "[control]\nspeed = 3");
        let e = BoardConfig::parse(&bad, "x.toml").unwrap_err().to_string();
        assert!(e.contains("x.toml") && e.contains("speed"), "{e}");
    }

    #[test]
    fn bad_limits_name_the_field() {
        let bad = AL5D.replacen("min_us = 600", "min_us = 2450", 1);
        let e = BoardConfig::parse(&bad, "x.toml").unwrap_err().to_string();
        assert!(e.contains("arm.joints[0].min_us"), "{e}");
    }
}
