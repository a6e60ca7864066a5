//! The bundle store: installed model bundles, atomic activation, rollback.
//!
//! # Operator's manual
//! The store lives at `store.root` in the board config (`/var/lib/armpilot/models` on the
//! robot; `--store` overrides it on every command):
//!
//! ```text
//! <root>/
//!   versions/<name>-<version>-<hash12>/   one verified bundle per directory, never edited
//!   current  -> versions/…                the bundle the service runs
//!   previous -> versions/…                what `armpilot rollback` goes back to
//!   staging/                              half-received bundles; emptied by the next install
//!   service-status.toml                   written by the running service (`armpilot status`)
//!   lock                                  flock(2): one install/rollback/gc at a time
//! ```
//!
//! `<hash12>` is the start of the sha256 of the bundle's `manifest.toml`, which lists the
//! sha256 of every other file, so one directory name is one exact set of bytes.
//!
//! - `armpilot install <dir | file.tar | ->` receives a bundle (`-`: a tar on stdin, so
//!   `ssh robot armpilot install - < bundle.tar` works), validates it — manifest, every
//!   sha256, the signature when `store.trusted_keys` is set, both ONNX models loaded with
//!   their shapes checked, the golden vectors replayed, and the joints, task count and
//!   pulse mapping checked against the board config — and only then activates it. A
//!   bundle that fails any check is refused with an error naming the file or field; the
//!   active bundle is not touched.
//! - `armpilot rollback` swaps `current` and `previous`; `armpilot rollback <dir name>`
//!   activates any installed version. Both re-check the target's hashes first.
//! - `armpilot status` shows current, previous, the installed versions, and what the
//!   running service has loaded and how its last reload went. `--check` exits non-zero
//!   when the service reports a failed reload of `current`; `--wait S` waits up to S
//!   seconds for the service to have loaded `current`.
//! - `armpilot gc --keep N` removes all but the N most recently installed versions, never
//!   `current` or `previous`.
//! - `armpilot keygen --out K` and `armpilot sign --key K <bundle dir>`: see [`sign`].
//!
//! # Crash safety
//! An install writes into `staging/<random>/`, fsyncs every file and the directories,
//! verifies the hashes of what is on disk, renames the directory into `versions/`, then
//! points a new symlink `current.tmp` at it and rename(2)s that over `current` and fsyncs
//! the root. Power may fail or the installer may be killed (`SIGKILL`) at any instant:
//! `current` always resolves to a complete, verified bundle (or, on a fresh store, does not
//! exist yet — the service then runs the packaged default bundle). `previous` is updated
//! just before `current` and is likewise always complete. Leftovers in `staging/` are
//! removed by the next install or gc. `tests/store_crash.rs` kills the real binary at
//! random points to check this.
//!
//! # For the runtime
//! [`Store::open`] + [`Store::current`] give the directory to load; a [`Watcher`] polled
//! every second or so reports when `current` changes (one readlink and one stat per
//! poll); the service reports what it loaded with [`ServiceStatus::write`].

mod error;
pub mod fsio;
mod install;
pub mod sign;
mod status;
mod unpack;
mod verify;
mod watch;

pub use error::StoreError;
pub use install::{InstallOptions, InstallReport, Source};
pub use status::{LoadedBundle, ReloadOutcome, ServiceStatus, unix_now};
pub use verify::{read_manifest, verify_bundle_dir};
pub use watch::Watcher;

use fsio::{StoreLock, fsync_dir, io_err, pause_point, random_name, remove_tree, swap_symlink};
use std::fs;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// Name of the file the service writes its state to, in the store root.
pub const SERVICE_STATUS_FILE: &str = "service-status.toml";

/// A bundle store at a root directory (see the module docs for the layout).
#[derive(Debug, Clone)]
pub struct Store {
    root: PathBuf,
}

/// One installed version.
#[derive(Debug, Clone)]
pub struct VersionInfo {
    /// Directory name under `versions/` (what `rollback` and `status` show).
    pub dir_name: String,
    /// Its directory, `versions/<dir_name>` under the store root.
    pub path: PathBuf,
    /// `model.name` / `model.version` from its manifest ("?" if unreadable).
    pub model_name: String,
    /// `model.version` from its manifest ("?" if unreadable).
    pub model_version: String,
    /// When it was installed (the directory's modification time).
    pub installed: SystemTime,
    /// `current` points at it.
    pub is_current: bool,
    /// `previous` points at it.
    pub is_previous: bool,
}

/// What `rollback` or an activation did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Activation {
    /// The version directory name `current` now points at.
    pub current: String,
    /// The version directory name `previous` now points at, if any.
    pub previous: Option<String>,
    /// False when the requested version was already current (nothing changed).
    pub changed: bool,
}

impl Store {
    /// The store at `root`. Creates nothing and never fails on a store that does not exist
    /// yet (then [`Store::current`] is `None`); fails only if `root` exists and is not a
    /// directory.
    pub fn open(root: &Path) -> Result<Store, StoreError> {
        if let Ok(m) = fs::metadata(root)
            && !m.is_dir()
        {
            return Err(StoreError::State {
                root: root.into(),
                what: "exists but is not a directory".into(),
            });
        }
        Ok(Store {
            root: root.to_path_buf(),
        })
    }

    /// Open the store, creating `root`, `versions/` and `staging/` if needed.
    pub fn create(root: &Path) -> Result<Store, StoreError> {
        let store = Store::open(root)?;
        for d in [
            store.root.clone(),
            store.versions_dir(),
            store.staging_dir(),
        ] {
            if !d.is_dir() {
                fs::create_dir_all(&d).map_err(io_err("create directory", &d))?;
                store.share(&d);
                if let Some(p) = d.parent().filter(|p| !p.as_os_str().is_empty()) {
                    fsync_dir(p)?;
                }
            }
        }
        Ok(store)
    }

    /// A store shared by a group (root directory group-writable, e.g. `2775
    /// armpilot:armpilot`: the service user and the deploy users in group `armpilot`):
    /// give `dir` the root's mode, so every member can install, roll back and gc.
    pub(crate) fn share(&self, dir: &Path) {
        use std::os::unix::fs::PermissionsExt;
        let Ok(md) = fs::metadata(&self.root) else {
            return;
        };
        let mode = md.permissions().mode() & 0o7777;
        if mode & 0o020 != 0 && dir != self.root {
            let _ = fs::set_permissions(dir, fs::Permissions::from_mode(mode));
        }
    }

    /// The store's root directory.
    pub fn root(&self) -> &Path {
        &self.root
    }
    /// `versions/` under the root, one directory per installed version.
    pub fn versions_dir(&self) -> PathBuf {
        self.root.join("versions")
    }
    pub(crate) fn staging_dir(&self) -> PathBuf {
        self.root.join("staging")
    }

    /// The directory `current` points at, if it exists.
    pub fn current(&self) -> Option<PathBuf> {
        self.link_name("current")
            .map(|n| self.versions_dir().join(n))
            .filter(|p| p.is_dir())
    }

    /// The directory `previous` points at, if it exists.
    pub fn previous(&self) -> Option<PathBuf> {
        self.link_name("previous")
            .map(|n| self.versions_dir().join(n))
            .filter(|p| p.is_dir())
    }

    /// The version directory name a link (`current`, `previous`) points at.
    pub fn link_name(&self, link: &str) -> Option<String> {
        let target = fs::read_link(self.root.join(link)).ok()?;
        Some(target.file_name()?.to_string_lossy().into_owned())
    }

    /// Every installed version, newest first.
    pub fn versions(&self) -> Result<Vec<VersionInfo>, StoreError> {
        let dir = self.versions_dir();
        let (cur, prev) = (self.link_name("current"), self.link_name("previous"));
        let mut out = Vec::new();
        let entries = match fs::read_dir(&dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
            Err(e) => {
                return Err(StoreError::Io {
                    op: "list",
                    path: dir,
                    source: e,
                });
            }
        };
        for e in entries {
            let e = e.map_err(io_err("list", &dir))?;
            let path = e.path();
            if !path.is_dir() {
                continue;
            }
            let dir_name = e.file_name().to_string_lossy().into_owned();
            let installed = fs::metadata(&path)
                .and_then(|m| m.modified())
                .unwrap_or(SystemTime::UNIX_EPOCH);
            let (model_name, model_version) = match read_manifest(&path, &dir_name) {
                Ok(m) => (m.model.name, m.model.version),
                Err(_) => ("?".into(), "?".into()),
            };
            out.push(VersionInfo {
                is_current: cur.as_deref() == Some(&dir_name),
                is_previous: prev.as_deref() == Some(&dir_name),
                dir_name,
                path,
                model_name,
                model_version,
                installed,
            });
        }
        out.sort_by(|a, b| {
            b.installed
                .cmp(&a.installed)
                .then(b.dir_name.cmp(&a.dir_name))
        });
        Ok(out)
    }

    /// `rollback`: activate `previous` (`to = None`) or the installed version `to`, after
    /// the same checks `install` and `armpilot run` make (`pipeline::prepare` against
    /// `opts.board`: hashes, signature when keys are configured, models, golden vectors,
    /// board fit, warm-up) — a version that `run` would refuse never becomes current.
    /// The old current becomes `previous`.
    pub fn rollback(
        &self,
        to: Option<&str>,
        opts: &InstallOptions,
    ) -> Result<Activation, StoreError> {
        if !self.versions_dir().is_dir() {
            return Err(self.state("has no versions/ directory: nothing was ever installed here"));
        }
        let _lock = StoreLock::acquire(&self.root)?;
        let cur = self.link_name("current");
        let target = match to {
            Some(name) => name.to_string(),
            None => self.link_name("previous").ok_or_else(|| {
                self.state("nothing to roll back to: there is no `previous` (only one bundle was ever activated)")
            })?,
        };
        if to.is_none() && cur.as_deref() == Some(target.as_str()) {
            return Err(self.state(&format!(
                "`previous` is the same version as `current` ({target})"
            )));
        }
        let dir = self.versions_dir().join(&target);
        let plain = !target.is_empty() && target != "." && target != ".." && !target.contains('/');
        if !plain || !dir.is_dir() {
            let names: Vec<String> = self.versions()?.into_iter().map(|v| v.dir_name).collect();
            return Err(self.state(&format!(
                "no installed version {target:?}; installed: {}",
                names.join(", ")
            )));
        }
        verify_bundle_dir(&dir, &target)?;
        crate::pipeline::prepare(&opts.board, &dir, crate::pipeline::Origin::Store).map_err(
            |source| StoreError::Prepare {
                bundle: format!("versions/{target}"),
                config: opts.config_path.clone(),
                source: Box::new(source),
            },
        )?;
        self.activate_locked(&target)
    }

    /// Point `current` at `versions/<name>` (which must be complete and verified), and
    /// `previous` at the old current. The caller holds the store lock.
    pub(crate) fn activate_locked(&self, name: &str) -> Result<Activation, StoreError> {
        let cur = self
            .link_name("current")
            .filter(|c| self.versions_dir().join(c).is_dir());
        if cur.as_deref() == Some(name) {
            return Ok(Activation {
                current: name.into(),
                previous: self.link_name("previous"),
                changed: false,
            });
        }
        // `previous` first, so the bundle the service may still be running stays linked
        // (and safe from gc) throughout; a crash between the two swaps leaves
        // previous == current, both complete.
        if let Some(c) = &cur {
            swap_symlink(&self.root.join("previous"), &Path::new("versions").join(c))?;
            pause_point("previous swapped");
        }
        swap_symlink(
            &self.root.join("current"),
            &Path::new("versions").join(name),
        )?;
        pause_point("current swapped");
        Ok(Activation {
            current: name.into(),
            previous: cur.or_else(|| self.link_name("previous")),
            changed: true,
        })
    }

    /// `gc --keep N`: remove all but the `keep` most recently installed versions, never
    /// `current` or `previous`; also empties `staging/`. Returns the removed names.
    pub fn gc(&self, keep: usize) -> Result<Vec<String>, StoreError> {
        if !self.versions_dir().is_dir() {
            return Ok(Vec::new());
        }
        let _lock = StoreLock::acquire(&self.root)?;
        self.clean_staging()?;
        let mut kept = 0;
        let mut removed = Vec::new();
        // The bundle the running service has loaded may be neither (two installs before
        // a reload): keep it too.
        let running: Option<PathBuf> = ServiceStatus::read(&self.root)
            .ok()
            .flatten()
            .and_then(|s| s.loaded)
            .map(|l| PathBuf::from(l.path));
        for v in self.versions()? {
            if v.is_current || v.is_previous {
                continue;
            }
            if running.as_ref().is_some_and(|r| r.ends_with(&v.dir_name)) {
                continue;
            }
            if kept < keep {
                kept += 1;
                continue;
            }
            // Out of versions/ in one rename, then deleted at leisure: a crash mid-delete
            // leaves junk in staging/, never a half-deleted version.
            let trash = self.staging_dir().join(format!("gc-{}", random_name()));
            fs::rename(&v.path, &trash).map_err(io_err("move out of versions/", &v.path))?;
            fsync_dir(&self.versions_dir())?;
            remove_tree(&trash)?;
            removed.push(v.dir_name);
        }
        Ok(removed)
    }

    /// Remove everything in `staging/` (left by killed installs). Caller holds the lock.
    pub(crate) fn clean_staging(&self) -> Result<usize, StoreError> {
        let dir = self.staging_dir();
        let mut n = 0;
        if let Ok(entries) = fs::read_dir(&dir) {
            for e in entries.flatten() {
                // Never let an undeletable leftover (another user's, say) block installs.
                match remove_tree(&e.path()) {
                    Ok(()) => n += 1,
                    Err(err) => {
                        log::warn!("store: cannot remove stale {}: {err}", e.path().display())
                    }
                }
            }
        }
        Ok(n)
    }

    fn state(&self, what: &str) -> StoreError {
        StoreError::State {
            root: self.root.clone(),
            what: what.to_string(),
        }
    }
}
