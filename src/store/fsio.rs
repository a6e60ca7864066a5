//! Durable file-system steps the store is built from: fsync'd writes, atomic symlink
//! swaps, the store lock, and random names.
//!
//! Every function here leaves the file system either as it was or in the new state, never
//! in between, as far as POSIX rename(2) and fsync(2) promise it: a file is written to a
//! temporary name in the same directory, fsync'd, renamed over the target, and the
//! directory is fsync'd so that the rename itself survives a power cut.

use std::fs::{self, File, OpenOptions};
use std::hash::{BuildHasher, Hasher};
use std::io::{self, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::{OpenOptionsExt, symlink};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use super::StoreError;

/// `StoreError::Io` for `op` on `path`.
pub(crate) fn io_err(op: &'static str, path: &Path) -> impl FnOnce(io::Error) -> StoreError {
    move |source| StoreError::Io {
        op,
        path: path.to_path_buf(),
        source,
    }
}

/// fsync a directory, so that entries created, renamed or removed in it are durable.
pub(crate) fn fsync_dir(dir: &Path) -> Result<(), StoreError> {
    let f = File::open(dir).map_err(io_err("open directory for fsync", dir))?;
    f.sync_all().map_err(io_err("fsync directory", dir))
}

/// A name nobody else will pick: 16 hex digits from the process's random hasher seed,
/// the pid, the time and a counter.
pub fn random_name() -> String {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u32(std::process::id());
    h.write_u64(COUNTER.fetch_add(1, Ordering::Relaxed));
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    h.write_u128(now.as_nanos());
    format!("{:016x}", h.finish())
}

/// Write `bytes` to `path` so that a reader sees the old contents or the new ones, never
/// a part: temp file in the same directory, fsync, rename, fsync the directory.
pub fn write_atomic(path: &Path, bytes: &[u8], mode: u32) -> Result<(), StoreError> {
    let dir = parent_of(path);
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", random_name()));
    let result = (|| {
        let mut f = OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(mode)
            .open(&tmp)
            .map_err(io_err("create", &tmp))?;
        f.write_all(bytes).map_err(io_err("write", &tmp))?;
        f.sync_all().map_err(io_err("fsync", &tmp))?;
        fs::rename(&tmp, path).map_err(io_err("rename into place", path))
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result?;
    fsync_dir(&dir)
}

fn parent_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Point the symlink `link` at `target` atomically: create `<link>.tmp`, rename(2) it over
/// `link`, fsync the directory. A reader resolves `link` to the old target or the new one;
/// there is no instant at which `link` is missing (unlike `ln -sfn`, which unlinks first).
pub fn swap_symlink(link: &Path, target: &Path) -> Result<(), StoreError> {
    let dir = parent_of(link);
    let name = link
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!("{name}.tmp"));
    // A leftover from a killed run: it was never `link` itself, so removing it is safe.
    match fs::remove_file(&tmp) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => {
            return Err(StoreError::Io {
                op: "remove stale",
                path: tmp,
                source: e,
            });
        }
    }
    symlink(target, &tmp).map_err(io_err("create symlink", &tmp))?;
    fs::rename(&tmp, link).map_err(io_err("rename symlink into place", link))?;
    fsync_dir(&dir)
}

/// The exclusive store lock (`<root>/lock`, flock(2)): one install, rollback or gc at a
/// time. Released when dropped, and by the kernel when the process dies (even by SIGKILL).
pub struct StoreLock {
    _file: File,
}

impl StoreLock {
    /// Take the lock, waiting for another holder (and saying so on stderr) if needed.
    pub fn acquire(root: &Path) -> Result<StoreLock, StoreError> {
        let path = root.join("lock");
        let file = OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .mode(0o664) // group-writable: a store may be shared by a group (see Store::share)
            .open(&path)
            .map_err(io_err("open lock file", &path))?;
        if fs::metadata(root)
            .is_ok_and(|m| std::os::unix::fs::PermissionsExt::mode(&m.permissions()) & 0o020 != 0)
        {
            // umask strips the group bit from `mode` above; a shared store needs it.
            let _ = file.set_permissions(std::os::unix::fs::PermissionsExt::from_mode(0o664));
        }
        let fd = file.as_raw_fd();
        // SAFETY: flock on a descriptor we own; no memory is passed.
        if unsafe { libc::flock(fd, libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let e = io::Error::last_os_error();
            if e.kind() != io::ErrorKind::WouldBlock {
                return Err(StoreError::Io {
                    op: "lock",
                    path,
                    source: e,
                });
            }
            log::warn!(
                "store {}: another install, rollback or gc is running; waiting for it",
                root.display()
            );
            // SAFETY: as above.
            if unsafe { libc::flock(fd, libc::LOCK_EX) } != 0 {
                return Err(StoreError::Io {
                    op: "lock",
                    path,
                    source: io::Error::last_os_error(),
                });
            }
        }
        Ok(StoreLock { _file: file })
    }
}

/// Remove a directory tree that is no longer reachable from `versions/` (already renamed
/// into `staging/`), ignoring "not found".
pub(crate) fn remove_tree(path: &Path) -> Result<(), StoreError> {
    match fs::remove_dir_all(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(StoreError::Io {
            op: "remove",
            path: path.to_path_buf(),
            source: e,
        }),
    }
}

/// Set a directory's modification time to now (records "installed at" for `gc`).
pub(crate) fn touch(path: &Path) {
    if let Ok(c) = std::ffi::CString::new(path.as_os_str().as_encoded_bytes()) {
        // SAFETY: a valid NUL-terminated path; a null `times` means "now".
        unsafe { libc::utimes(c.as_ptr(), std::ptr::null()) };
    }
}

/// Test hook for `tests/store_crash.rs`: when `ARMPILOT_STORE_PAUSE_MS` is set, sleep that
/// long at each named step of an install or rollback, so that a SIGKILL can land between
/// any two of them. Unset (always, in production) it costs one cached lookup.
pub(crate) fn pause_point(step: &str) {
    static PAUSE: std::sync::OnceLock<Option<u64>> = std::sync::OnceLock::new();
    let pause = PAUSE.get_or_init(|| {
        std::env::var("ARMPILOT_STORE_PAUSE_MS")
            .ok()
            .and_then(|v| v.parse().ok())
    });
    if let Some(ms) = pause {
        eprintln!("armpilot store: pause at step {step}");
        std::thread::sleep(std::time::Duration::from_millis(*ms));
    }
}
