//! `service-status.toml`: what the running service has loaded, and how its last reload
//! went. Written by the service (atomically: temp file, fsync, rename) at start-up and
//! after every reload attempt; read by `armpilot status`.
//!
//! ```toml
//! pid = 812
//! started_unix = 1734012000
//! updated_unix = 1734012345
//!
//! [loaded]
//! path = "/var/lib/armpilot/models/versions/mine-1.0.0-3f2a9c0d1e4b"
//! name = "mine"
//! version = "1.0.0"
//! loaded_unix = 1734012345
//!
//! [last_reload]
//! at_unix = 1734012345
//! trigger = "sighup"            # or "current-changed", "startup"
//! requested = "/var/lib/armpilot/models/versions/mine-1.0.0-3f2a9c0d1e4b"
//! ok = true
//! message = "swapped in at tick 5123 (load 0.31 s)"
//! ```
//!
//! A service that could not start `current` and runs a fallback says so in a top-level
//! `fallback = "wanted …: <why>"` (cleared by the next successful reload); one that could
//! start nothing writes `loaded` absent and `last_reload.ok = false` before it exits, so
//! `status --check` fails in both cases.

use super::fsio::write_atomic;
use super::{SERVICE_STATUS_FILE, StoreError};
use crate::model::Manifest;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// The service's state as `armpilot status` shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServiceStatus {
    /// Pid of the service process that wrote this.
    pub pid: u32,
    /// When the service started, Unix seconds.
    pub started_unix: u64,
    /// Set by [`ServiceStatus::write`].
    #[serde(default)]
    pub updated_unix: u64,
    /// The bundle the control loop is running now.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loaded: Option<LoadedBundle>,
    /// The outcome of the latest load or reload attempt.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_reload: Option<ReloadOutcome>,
    /// Set while the service runs a fallback because the bundle it should run (the
    /// store's `current`) could not start: what it wanted, and why it was refused.
    /// Cleared when a reload loads a bundle. `status --check` fails while it is set.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fallback: Option<String>,
}

/// A bundle the service has loaded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoadedBundle {
    /// The bundle directory (resolved: `versions/<dir>`, not the `current` link).
    pub path: String,
    /// The manifest's model name.
    pub name: String,
    /// The manifest's model version.
    pub version: String,
    /// When it was loaded, Unix seconds.
    pub loaded_unix: u64,
}

/// One load or reload attempt and how it went.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReloadOutcome {
    /// When it was attempted, Unix seconds.
    pub at_unix: u64,
    /// What asked for it: "startup", "sighup", "current-changed".
    pub trigger: String,
    /// The bundle directory it tried to load.
    pub requested: String,
    /// Whether the bundle was loaded.
    pub ok: bool,
    /// On failure, the error (the old bundle keeps running); on success, a summary.
    pub message: String,
}

/// Seconds since the Unix epoch.
pub fn unix_now() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

impl ServiceStatus {
    /// A status for this process, started now, nothing loaded yet.
    pub fn new() -> ServiceStatus {
        ServiceStatus {
            pid: std::process::id(),
            started_unix: unix_now(),
            updated_unix: 0,
            loaded: None,
            last_reload: None,
            fallback: None,
        }
    }

    /// Record a successful load of the bundle in `dir` (with its manifest).
    pub fn record_loaded(
        &mut self,
        dir: &Path,
        manifest: &Manifest,
        trigger: &str,
        message: impl Into<String>,
    ) {
        let path = resolved(dir);
        let now = unix_now();
        self.fallback = None;
        self.loaded = Some(LoadedBundle {
            path: path.clone(),
            name: manifest.model.name.clone(),
            version: manifest.model.version.clone(),
            loaded_unix: now,
        });
        self.last_reload = Some(ReloadOutcome {
            at_unix: now,
            trigger: trigger.into(),
            requested: path,
            ok: true,
            message: message.into(),
        });
    }

    /// Record a failed load of `dir` (`loaded` stays what it was: the old bundle runs on).
    pub fn record_failure(&mut self, dir: &Path, trigger: &str, error: impl Into<String>) {
        self.last_reload = Some(ReloadOutcome {
            at_unix: unix_now(),
            trigger: trigger.into(),
            requested: resolved(dir),
            ok: false,
            message: error.into(),
        });
    }

    /// Write `<root>/service-status.toml` atomically (sets `updated_unix`).
    pub fn write(&self, root: &Path) -> Result<(), StoreError> {
        let mut s = self.clone();
        s.updated_unix = unix_now();
        let text = toml::to_string(&s).map_err(|e| StoreError::State {
            root: root.to_path_buf(),
            what: format!("cannot serialise {SERVICE_STATUS_FILE}: {e}"),
        })?;
        std::fs::create_dir_all(root).map_err(super::fsio::io_err("create directory", root))?;
        write_atomic(&root.join(SERVICE_STATUS_FILE), text.as_bytes(), 0o644)
    }

    /// Read `<root>/service-status.toml`; `Ok(None)` if there is none.
    pub fn read(root: &Path) -> Result<Option<ServiceStatus>, StoreError> {
        let path = root.join(SERVICE_STATUS_FILE);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => {
                return Err(StoreError::Io {
                    op: "read",
                    path,
                    source: e,
                });
            }
        };
        toml::from_str(&text)
            .map(Some)
            .map_err(|e| StoreError::State {
                root: root.to_path_buf(),
                what: format!("{SERVICE_STATUS_FILE}: {e}"),
            })
    }

    /// Is the process that wrote this still alive (same pid namespace)?
    pub fn is_alive(&self) -> bool {
        // SAFETY: signal 0 only checks that the pid exists; nothing is delivered.
        let r = unsafe { libc::kill(self.pid as libc::pid_t, 0) };
        r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
    }
}

impl Default for ServiceStatus {
    fn default() -> Self {
        Self::new()
    }
}

/// `dir` with symlinks resolved (so `current` is recorded as the version it pointed at).
fn resolved(dir: &Path) -> String {
    std::fs::canonicalize(dir)
        .unwrap_or_else(|_| PathBuf::from(dir))
        .display()
        .to_string()
}
