//! Live reload: new bundles are loaded and validated off the control thread, and swapped in
//! at a tick boundary.
//!
//! A housekeeping thread watches the store's `current` link (once per `poll`) and a
//! SIGHUP flag (`systemctl reload armpilot`); with `run --bundle DIR` only SIGHUP, which
//! then reloads DIR (logged either way). On either it opens the bundle, checks its
//! hashes and golden vectors and its fit to the board, and builds everything the loop
//! needs (policy, preprocessor, buffers). The loop takes it with a non-blocking
//! `try_recv` at the start of a tick; if a task is running, the new policy starts it
//! afresh (LSTM state reset; a bundle with `encoder.latched` takes those dimensions from
//! the first picture after the swap, where the arm may already stand in the view, not
//! from the task's first). The old bundle is handed back and dropped on the
//! housekeeping thread, so no tick pays for freeing it, and its pages are given back to
//! the system (`malloc_trim`: glibc would keep them); `service-status.toml` names the new
//! bundle only once the loop has swapped it in. A bundle that fails any check — hashes,
//! signature (when `store.trusted_keys` is set), golden vectors, fit to the board — is
//! reported (log + `service-status.toml`) and the old one keeps running. The sampling bias
//! follows the new bundle (unless the board config sets one); a different control rate is
//! refused (it needs a restart: the schedule and the servos' `T` are built on it).

use super::{LoopSettings, Runtime};
use crate::board::BoardConfig;
use crate::model::Manifest;
use crate::pipeline::{self, Origin, Pipeline, PrepareError};
use crate::store::{ServiceStatus, Store, Watcher};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;
use thiserror::Error;

/// Everything the loop swaps in at once: the prepared bundle, and why it was loaded.
pub struct Prepared {
    trigger: &'static str,
    pipe: Pipeline,
}

/// Why a reload was refused (the old bundle keeps running).
#[derive(Debug, Error)]
pub enum ReloadError {
    /// The bundle failed one of `pipeline::prepare`'s checks.
    #[error(transparent)]
    Prepare(#[from] PrepareError),
    /// The bundle asks for another control rate than the loop runs at.
    #[error(
        "the bundle's control rate ({new_hz:.2} Hz) differs from the running one ({running_hz:.2} Hz): restart the service to change the rate"
    )]
    Rate {
        /// The new bundle's rate.
        new_hz: f32,
        /// The running rate.
        running_hz: f32,
    },
}

/// How the reloader follows bundles beyond the default (the store's `current`).
#[derive(Debug, Clone, Default)]
pub struct ReloadOptions {
    /// Why the running bundle is a fallback (`run`'s start-up chain): written to the
    /// status file until a reload succeeds.
    pub fallback: Option<String>,
    /// `run --bundle DIR`: SIGHUP reloads this directory (the operator's own, so no
    /// signature is required) and the store's `current` is not followed.
    pub fixed: Option<PathBuf>,
}

/// The result of the last reload attempt, for tests and `status`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LastReload {
    /// No reload attempted yet.
    None,
    /// The bundle in this directory was swapped in by the loop.
    Loaded(PathBuf),
    /// The bundle in this directory was refused, with the error message.
    Failed(PathBuf, String),
}

/// The housekeeping thread that prepares new bundles, and the channels to the loop.
pub struct Reloader {
    rx: Receiver<Prepared>,
    back: SyncSender<Prepared>,
    stop: Arc<AtomicBool>,
    last: Arc<Mutex<LastReload>>,
    thread: Option<JoinHandle<()>>,
}

impl Reloader {
    /// Watch `store_root` (and `hup`, set by the SIGHUP handler) every `poll`. `running`
    /// is the bundle directory the loop runs now (reported in the status file); `opts`
    /// says whether it is a fallback and whether `--bundle` fixed the directory.
    pub fn spawn(
        board: BoardConfig,
        settings: LoopSettings,
        store_root: PathBuf,
        running: &Pipeline,
        hup: Arc<AtomicBool>,
        poll: Duration,
        opts: ReloadOptions,
    ) -> Reloader {
        let (tx, rx) = sync_channel::<Prepared>(1);
        let (back, back_rx) = sync_channel::<Prepared>(2);
        let stop = Arc::new(AtomicBool::new(false));
        let last = Arc::new(Mutex::new(LastReload::None));
        let mut status = ServiceStatus::new();
        status.record_loaded(
            running.dir(),
            running.policy().bundle().manifest(),
            "startup",
            "loaded at start-up",
        );
        status.fallback = opts.fallback;
        let fixed = opts.fixed;
        write_status(&status, &store_root);
        let (stop2, last2) = (stop.clone(), last.clone());
        let store = Store::open(&store_root).ok();
        let mut watcher = store.as_ref().map(Watcher::new);
        let mut pending: Option<(PathBuf, Manifest, &'static str, String)> = None;
        let thread = std::thread::Builder::new()
            .name("armpilot-reload".into())
            .spawn(move || {
                while !stop2.load(Ordering::Relaxed) {
                    // The loop hands back what it replaced: drop it here, record the swap.
                    while let Ok(old) = back_rx.try_recv() {
                        drop(old);
                        release_freed_memory();
                        if let Some((dir, manifest, trigger, msg)) = pending.take() {
                            status.record_loaded(&dir, &manifest, trigger, msg);
                            write_status(&status, &store_root);
                            *last2.lock().unwrap_or_else(|e| e.into_inner()) = LastReload::Loaded(dir);
                        }
                    }
                    let want = if hup.swap(false, Ordering::SeqCst) {
                        let dir = fixed.clone().or_else(|| store.as_ref().and_then(Store::current));
                        match &dir {
                            Some(d) => log::info!("SIGHUP: reloading {}", d.display()),
                            None => log::warn!("SIGHUP: the store has no current bundle; nothing to reload"),
                        }
                        dir.map(|d| (d, "sighup"))
                    } else if fixed.is_none() {
                        watcher.as_mut().and_then(Watcher::poll).map(|d| (d, "current-changed"))
                    } else {
                        None
                    };
                    let origin = if fixed.is_some() { Origin::CommandLine } else { Origin::Store };
                    if let Some((dir, trigger)) = want {
                        match prepare(&board, &settings, &dir, trigger, origin) {
                            Ok(p) => {
                                let m = p.pipe.policy().bundle().manifest();
                                let msg = format!("loaded {} {}", m.model.name, m.model.version);
                                pending = Some((dir.clone(), m.clone(), trigger, msg.clone()));
                                log::info!("reload ({trigger}): {msg} from {}; swapping in at the next tick", dir.display());
                                if tx.send(p).is_err() {
                                    return;
                                }
                            }
                            Err(e) => {
                                log::error!("reload ({trigger}) of {} refused, the old bundle keeps running: {e}", dir.display());
                                let e = e.to_string();
                                status.record_failure(&dir, trigger, e.clone());
                                *last2.lock().unwrap_or_else(|e| e.into_inner()) = LastReload::Failed(dir, e);
                                write_status(&status, &store_root);
                                // What the refused bundle had loaded is freed by now.
                                release_freed_memory();
                            }
                        }
                    }
                    std::thread::sleep(poll);
                }
            })
            .ok();
        Reloader {
            rx,
            back,
            stop,
            last,
            thread,
        }
    }

    /// The result of the last reload attempt.
    pub fn last(&self) -> LastReload {
        self.last.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }
}

impl Drop for Reloader {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // Unblock a pending send, then wait for the thread.
        while self.rx.try_recv().is_ok() {}
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn write_status(s: &ServiceStatus, root: &Path) {
    if let Err(e) = s.write(root) {
        log::warn!("cannot write the service status: {e}");
    }
}

/// `pipeline::prepare` for a store bundle, then the one check a running loop adds: the
/// same control rate.
fn prepare(
    board: &BoardConfig,
    s: &LoopSettings,
    dir: &Path,
    trigger: &'static str,
    origin: Origin,
) -> Result<Prepared, ReloadError> {
    let pipe = pipeline::prepare(board, dir, origin)?;
    let fresh = pipe.settings();
    if fresh.period != s.period {
        return Err(ReloadError::Rate {
            new_hz: 1.0 / fresh.period.as_secs_f32(),
            running_hz: 1.0 / s.period.as_secs_f32(),
        });
    }
    Ok(Prepared { trigger, pipe })
}

impl Runtime {
    /// At a tick boundary: swap in a prepared bundle if one is waiting.
    pub(super) fn poll_reload(&mut self) {
        let Some(r) = self.reload.as_ref() else {
            return;
        };
        let mut p: Prepared = match r.rx.try_recv() {
            Ok(p) => p,
            Err(TryRecvError::Empty | TryRecvError::Disconnected) => return,
        };
        std::mem::swap(&mut self.pipe, &mut p.pipe);
        if let Some(f) = self.flight.as_mut() {
            f.set_pipeline(&self.board, &self.pipe);
        }
        if let Some(task) = self.state.running_task()
            && self.pipe.policy.reset(usize::from(task)).is_err()
        {
            // The new model lacks the running task: stop it safely.
            self.end_task(super::state::StopReason::Fault);
        }
        self.stats.counters.reloads += 1;
        log::info!(
            "bundle from {} ({}) swapped in",
            self.pipe.dir().display(),
            p.trigger
        );
        // Hand the old one back to be dropped off the control thread (the channel holds
        // two; the housekeeping thread drains it every poll).
        if let Some(r) = self.reload.as_ref() {
            let _ = r.back.try_send(p);
        }
    }
}

/// Give the pages of a dropped pipeline (the old bundle's weights, tract's plan and
/// scratch) back to the system. glibc keeps freed memory in the arena of the thread that
/// allocated it: in the 10⁶-tick soak (a reload every 20,000 ticks) resident memory rose
/// from 41 to 98 MiB over the first ten reloads and stayed there — not a leak: one
/// `malloc_trim(0)` on that process brought it back to 43 MiB. Runs on the reload thread,
/// after a swap (the control thread may wait on an arena lock for the trim's
/// milliseconds then), and after a refused bundle. Other C libraries need nothing.
fn release_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only walks and shrinks the allocator's own free lists.
    unsafe {
        libc::malloc_trim(0);
    }
}
