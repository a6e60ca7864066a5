//! Noticing that `current` changed (an install or rollback), for the running service.
//!
//! A [`Watcher`] remembers what `current` resolved to (link target, device and inode of
//! the version directory) and [`Watcher::poll`] compares: one readlink(2) and one stat(2),
//! no inotify. Poll it from the service's housekeeping thread every second or so, never
//! from the control loop:
//!
//! ```no_run
//! # use armpilot::store::{Store, Watcher};
//! let store = Store::open("/var/lib/armpilot/models".as_ref()).unwrap();
//! let mut watcher = Watcher::new(&store);
//! loop {
//!     if let Some(dir) = watcher.poll() {
//!         // load + validate `dir` off the control thread, then swap it in at a tick boundary
//!     }
//!     std::thread::sleep(std::time::Duration::from_secs(1));
//! }
//! ```

use super::Store;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq, Eq)]
struct Seen {
    target: PathBuf,
    dev: u64,
    ino: u64,
}

/// Reports changes of the store's `current` link.
#[derive(Debug, Clone)]
pub struct Watcher {
    root: PathBuf,
    last: Option<Seen>,
}

impl Watcher {
    /// Start watching; what `current` resolves to now counts as already seen.
    pub fn new(store: &Store) -> Watcher {
        let root = store.root().to_path_buf();
        let last = look(&root);
        Watcher { root, last }
    }

    /// Start watching, with nothing counted as seen: the first poll reports the current
    /// bundle (if any).
    pub fn unseen(store: &Store) -> Watcher {
        Watcher {
            root: store.root().to_path_buf(),
            last: None,
        }
    }

    /// `Some(dir)` when `current` now resolves to a different version directory than at
    /// the last poll; `dir` is that version's directory (`<root>/versions/<name>`), which
    /// does not change under the caller if `current` moves again. `None`: no change, or
    /// `current` does not resolve to a directory (nothing to load).
    pub fn poll(&mut self) -> Option<PathBuf> {
        let now = look(&self.root);
        if now == self.last {
            return None;
        }
        self.last = now.clone();
        now.map(|s| self.root.join(s.target))
    }
}

fn look(root: &Path) -> Option<Seen> {
    let target = std::fs::read_link(root.join("current")).ok()?;
    let md = std::fs::metadata(root.join(&target)).ok()?;
    md.is_dir().then(|| Seen {
        target,
        dev: md.dev(),
        ino: md.ino(),
    })
}
