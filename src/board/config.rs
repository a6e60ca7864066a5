//! The board config (`board/al5d.toml`): everything about this robot that is not the model.
//!
//! Read once at start-up with `deny_unknown_fields`, checked by [`BoardConfig::validate`],
//! and never re-read by the control loop. Each section's type lives with its device module.

use crate::buttons::ButtonsConfig;
use crate::camera::CameraConfig;
use crate::field::FieldError;
use crate::servo::{ArmConfig, SerialConfig};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The whole board config file, one field per section.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardConfig {
    /// `[serial]`: the SSC-32U's port and baud rate.
    pub serial: SerialConfig,
    /// `[arm]`: the joints (channels, pulse limits) and motion limits.
    pub arm: ArmConfig,
    /// `[camera]`: the camera backend and its format.
    pub camera: CameraConfig,
    /// `[buttons]`: the task and stop buttons, and the LEDs.
    pub buttons: ButtonsConfig,
    /// `[control]`: the control loop.
    pub control: ControlConfig,
    /// `[store]`: the bundle store.
    pub store: StoreConfig,
    /// `[teleop]` (optional): the teleoperation device and speed for `armpilot record`.
    #[serde(default)]
    pub teleop: crate::teleop::TeleopSection,
    /// `[recorder]` (optional): the flight recorder of `armpilot run`.
    #[serde(default)]
    pub recorder: RecorderConfig,
}

/// `[recorder]`: the flight recorder keeps the last `seconds` of acting ticks (the
/// network's input, the policy's state before the tick, the samples, the commands, the
/// stage timings) and writes them as a dataset episode on a fault or SIGUSR1
/// (`runtime::flight`; `armpilot replay` runs them again). Memory: two rings of
/// `seconds × rate` ticks of `3·H·W` floats (4 Hz, 15 s, 128×128: ≈ 24 MB).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecorderConfig {
    /// Seconds of ticks kept; 0 turns the recorder off.
    #[serde(default)]
    pub seconds: f32,
    /// Where the dumps go: a dataset directory (created, appended to).
    #[serde(default = "default_recorder_dir")]
    pub dir: PathBuf,
    /// This many acting ticks in a row with safety corrections count as a fault (0: never).
    #[serde(default = "default_clamp_burst")]
    pub clamp_burst: u32,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        RecorderConfig {
            seconds: 0.0,
            dir: default_recorder_dir(),
            clamp_burst: default_clamp_burst(),
        }
    }
}

fn default_recorder_dir() -> PathBuf {
    PathBuf::from("/var/lib/armpilot/flight")
}

fn default_clamp_burst() -> u32 {
    8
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
    /// Threads the models' large matrix products may use (tract's executor; default 1:
    /// everything on the control thread). 2–4 on a 4-core Pi leaves a core for the
    /// camera and the serial link; the results do not depend on it (each output tile
    /// is summed by one thread in the same order).
    #[serde(default = "default_model_threads")]
    pub model_threads: usize,
}

fn default_stats_interval() -> f32 {
    10.0
}

fn default_model_threads() -> usize {
    1
}

/// `[store]`: where installed model bundles live (see `crate::store`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoreConfig {
    /// The store's directory (`/var/lib/armpilot/models` on the robot).
    pub root: PathBuf,
    /// Hex ed25519 public keys; when any are listed, only bundles signed by one are accepted.
    #[serde(default)]
    pub trusted_keys: Vec<String>,
    /// The largest tensor a bundle's models may declare or fold to, MiB (default 256):
    /// larger ones are refused before they are allocated (`model::budget`).
    #[serde(default = "default_max_tensor_mib")]
    pub max_tensor_mib: u64,
}

fn default_max_tensor_mib() -> u64 {
    crate::model::budget::DEFAULT_MAX_TENSOR_BYTES >> 20
}

impl StoreConfig {
    /// `max_tensor_mib` in bytes.
    pub fn max_tensor_bytes(&self) -> u64 {
        self.max_tensor_mib << 20
    }
}

/// Why the board config cannot be used.
#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("board config {path}: cannot read: {source}")]
    /// The file cannot be read.
    Read {
        /// The config file's path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    #[error("board config {path}: {source}")]
    /// The file is not valid TOML for a board config (syntax, type or unknown key).
    Parse {
        /// The config file's path.
        path: String,
        /// The TOML error (it names the key).
        source: toml::de::Error,
    },
    #[error("board config {path}: {source}")]
    /// A value failed validation (`BoardConfig::parse` checks every section).
    Field {
        /// The config file's path.
        path: String,
        /// Which field is wrong and what it should hold.
        source: FieldError,
    },
}

/// A field of an older board config that a new one names differently: the error says what
/// to write instead (serde alone would only say "unknown field").
fn replaced_field(text: &str) -> Option<FieldError> {
    let table: toml::Table = text.parse().ok()?;
    let old = table.get("arm")?.get("max_step_us")?;
    let hint = old
        .as_integer()
        .map(|v| {
            format!(
                " (your {v} µs a tick is {} µs/s at a model's 4 Hz, {} at 30 Hz)",
                v.saturating_mul(4),
                v.saturating_mul(30)
            )
        })
        .unwrap_or_default();
    Some(FieldError::new(
        "arm.max_step_us",
        format!(
            "nothing: the per-tick step was replaced by arm.max_speed_us_per_s, a joint's top speed in µs per second whatever the tick rate{hint}; board/al5d.toml ships 3600"
        ),
    ))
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
        if let Some(e) = replaced_field(text) {
            return Err(ConfigError::Field {
                path: path.to_string(),
                source: e,
            });
        }
        let cfg: BoardConfig = toml::from_str(text).map_err(|source| ConfigError::Parse {
            path: path.to_string(),
            source,
        })?;
        cfg.validate().map_err(|source| ConfigError::Field {
            path: path.to_string(),
            source,
        })?;
        Ok(cfg)
    }

    fn validate(&self) -> Result<(), FieldError> {
        self.serial.validate()?;
        self.arm.validate()?;
        self.camera.validate()?;
        self.buttons.validate(self.buttons.task_pins.len().max(1))?;
        self.teleop.validate()?;
        let c = &self.control;
        if let Some(r) = c.rate_hz
            && !(r.is_finite() && r > 0.0 && r <= 100.0)
        {
            return Err(FieldError::new("control.rate_hz", "a rate in (0, 100] Hz"));
        }
        if let Some(b) = c.bias
            && !(b.is_finite() && (0.0..=10.0).contains(&b))
        {
            return Err(FieldError::new("control.bias", "a bias b in 0..=10"));
        }
        if !(c.task_time_limit_s.is_finite()
            && c.task_time_limit_s > 0.0
            && c.task_time_limit_s <= 86_400.0)
        {
            return Err(FieldError::new(
                "control.task_time_limit_s",
                "a time in (0, 86400] seconds",
            ));
        }
        if !(c.stats_interval_s.is_finite()
            && c.stats_interval_s > 0.0
            && c.stats_interval_s <= 86_400.0)
        {
            return Err(FieldError::new(
                "control.stats_interval_s",
                "a time in (0, 86400] seconds",
            ));
        }
        if !(1..=crate::model::MAX_MODEL_THREADS).contains(&c.model_threads) {
            return Err(FieldError::new(
                "control.model_threads",
                format!(
                    "1..={} threads for the models (1: the control thread only)",
                    crate::model::MAX_MODEL_THREADS
                ),
            ));
        }
        if !(self.recorder.seconds.is_finite() && (0.0..=600.0).contains(&self.recorder.seconds)) {
            return Err(FieldError::new(
                "recorder.seconds",
                "0..=600 seconds of ticks to keep (0: off)",
            ));
        }
        if !(1..=1 << 16).contains(&self.store.max_tensor_mib) {
            return Err(FieldError::new(
                "store.max_tensor_mib",
                "1..=65536 MiB (the largest tensor a model may use)",
            ));
        }
        for (i, k) in self.store.trusted_keys.iter().enumerate() {
            if k.len() != 64 || !k.bytes().all(|b| b.is_ascii_hexdigit()) {
                return Err(FieldError::new(
                    format!("store.trusted_keys[{i}]"),
                    "a 64-digit hex ed25519 public key",
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const AL5D: &str = include_str!("../../board/al5d.toml");
    const SIM: &str = include_str!("../../board/sim.toml");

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
    fn an_old_per_tick_step_says_what_replaced_it() {
        let old = AL5D.replace("max_speed_us_per_s = 3600", "max_step_us = 120");
        let e = BoardConfig::parse(&old, "old.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("old.toml")
                && e.contains("arm.max_step_us")
                && e.contains("arm.max_speed_us_per_s")
                && e.contains("480 µs/s at a model's 4 Hz"),
            "{e}"
        );
        // beside the new field too: still refused, never silently ignored
        let both = AL5D.replace(
            "max_speed_us_per_s = 3600",
            "max_speed_us_per_s = 3600\nmax_step_us = 120",
        );
        let e = BoardConfig::parse(&both, "x.toml").unwrap_err().to_string();
        assert!(e.contains("arm.max_step_us"), "{e}");
        // any value, any type: an error naming the field, never an overflow
        for v in [
            "9223372036854775807",
            "-9223372036854775808",
            "\"fast\"",
            "1.5",
        ] {
            let odd = AL5D.replace("max_speed_us_per_s = 3600", &format!("max_step_us = {v}"));
            let e = BoardConfig::parse(&odd, "x.toml").unwrap_err().to_string();
            assert!(e.contains("arm.max_speed_us_per_s"), "{v}: {e}");
        }
    }

    #[test]
    fn bad_limits_name_the_field() {
        let bad = AL5D.replacen("min_us = 600", "min_us = 2450", 1);
        let e = BoardConfig::parse(&bad, "x.toml").unwrap_err().to_string();
        assert!(e.contains("arm.joints[0].min_us"), "{e}");
    }

    #[test]
    fn a_speed_limit_that_would_turn_the_limit_off_is_refused() {
        for v in ["0", "20001", "65535"] {
            let bad = AL5D.replace(
                "max_speed_us_per_s = 3600",
                &format!("max_speed_us_per_s = {v}"),
            );
            let e = BoardConfig::parse(&bad, "x.toml").unwrap_err().to_string();
            assert!(
                e.contains("arm.max_speed_us_per_s") && e.contains("1..=20000"),
                "{v}: {e}"
            );
        }
        let ok = AL5D.replace("max_speed_us_per_s = 3600", "max_speed_us_per_s = 20000");
        BoardConfig::parse(&ok, "x.toml").unwrap();
        let bad = AL5D.replace("speed_mm_s = 120.0", "speed_mm_s = -1.0");
        let e = BoardConfig::parse(&bad, "x.toml").unwrap_err().to_string();
        assert!(e.contains("teleop.speed_mm_s"), "{e}");
    }
}
