//! `armpilot run`: the service on the robot.
//!
//! Loads the board config and the bundle — `--bundle` when given; else the first that
//! starts of the store's `current`, its `previous`, `control.bundle` and the packaged
//! default (a fallback is logged at ERROR and written to the status file, so
//! `armpilot status --check` fails until a good bundle is loaded) — opens the real devices, starts (camera,
//! warm-up, homing), tells systemd `READY=1`, then ticks until SIGINT/SIGTERM, when it
//! homes (and releases if configured) and exits 0. SIGUSR1 makes the flight recorder
//! write its last seconds of ticks (`[recorder]`, `runtime::flight`). SIGHUP, or `current` changing in the
//! store, reloads the bundle off the control thread (see `runtime::reload`).
//! `WATCHDOG=1` is sent every half watchdog period while ticks complete; a hung loop is
//! restarted by systemd (`WatchdogSec` in board/armpilot.service).

use crate::cli::model::default_bundle_dir;
use anyhow::{Context, Result};
use armpilot::board::BoardConfig;
use armpilot::pipeline::{self, Origin, Pipeline};
use armpilot::runtime::reload::{ReloadOptions, Reloader};
use armpilot::runtime::{Runtime, devices};
use armpilot::store::ServiceStatus;
use sd_notify::NotifyState;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct RunArgs {
    /// Board config.
    #[arg(long, default_value = "/etc/armpilot/al5d.toml")]
    pub config: PathBuf,
    /// Bundle directory (default: the store's current bundle, else the packaged default).
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// Override `serial.port`.
    #[arg(long)]
    pub port: Option<String>,
    /// Stop by itself after this many seconds (bring-up and tests).
    #[arg(long)]
    pub seconds: Option<f64>,
}

/// A bundle `run` may start, in order of preference.
#[derive(Debug, Clone)]
pub struct Candidate {
    /// The bundle directory.
    pub dir: PathBuf,
    /// Where it comes from (decides whether its signature is checked).
    pub origin: Origin,
    /// How the log and the status file name it.
    pub what: &'static str,
}

/// The bundles to try, best first: `--bundle` alone when given (the operator's own
/// choice: no fallback); else the store's `current`, then its `previous`, then
/// `control.bundle`, then the packaged default. A `current` or `previous` link that
/// points at nothing is logged at ERROR here (it is a damaged store, not a choice).
pub fn candidates(arg: Option<&Path>, board: &BoardConfig) -> Vec<Candidate> {
    if let Some(b) = arg {
        return vec![Candidate {
            dir: b.to_path_buf(),
            origin: Origin::CommandLine,
            what: "--bundle",
        }];
    }
    let mut out = Vec::new();
    if let Ok(store) = armpilot::store::Store::open(&board.store.root) {
        for (link, what) in [("current", "store current"), ("previous", "store previous")] {
            let dir = match link {
                "current" => store.current(),
                _ => store.previous(),
            };
            match (dir, store.link_name(link)) {
                (Some(dir), _) => {
                    if !out.iter().any(|c: &Candidate| same_dir(&c.dir, &dir)) {
                        out.push(Candidate {
                            dir,
                            origin: Origin::Store,
                            what,
                        });
                    }
                }
                (None, Some(name)) => log::error!(
                    "store {}: `{link}` points at versions/{name}, which does not exist \
                     (removed by hand?); trying the next bundle",
                    board.store.root.display()
                ),
                (None, None) => {}
            }
        }
    }
    if let Some(b) = &board.control.bundle {
        out.push(Candidate {
            dir: b.clone(),
            origin: Origin::BoardConfig,
            what: "control.bundle",
        });
    }
    out.push(Candidate {
        dir: default_bundle_dir(),
        origin: Origin::Packaged,
        what: "packaged default",
    });
    out
}

fn same_dir(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}

/// The first candidate that `pipeline::prepare` accepts, and — when that is not the
/// first candidate — why the better ones were refused (for the status file). Every
/// refusal is logged at ERROR. With no candidate left, the status file says so (the
/// service is then not running, and `status --check` fails) and the error names each
/// refusal.
pub fn start_first(board: &BoardConfig, cands: &[Candidate]) -> Result<(Pipeline, Option<String>)> {
    let mut refused: Vec<String> = Vec::new();
    for (i, c) in cands.iter().enumerate() {
        log::info!("bundle {} ({})", c.dir.display(), c.what);
        match pipeline::prepare(board, &c.dir, c.origin) {
            Ok(pipe) => {
                let fallback = (i > 0).then(|| {
                    let why = format!(
                        "running the {} ({}) because {}",
                        c.what,
                        c.dir.display(),
                        refused.join("; and ")
                    );
                    log::error!("FALLBACK: {why}");
                    why
                });
                return Ok((pipe, fallback));
            }
            Err(e) => {
                let why = format!("{} {} was refused: {e}", c.what, c.dir.display());
                log::error!("{why}");
                refused.push(why);
            }
        }
    }
    let why = refused.join("; ");
    let mut status = ServiceStatus::new();
    let first = cands.first().map(|c| c.dir.clone()).unwrap_or_default();
    status.record_failure(&first, "startup", format!("no bundle could start: {why}"));
    if let Err(e) = status.write(&board.store.root) {
        log::warn!("cannot write the status file: {e}");
    }
    anyhow::bail!("no bundle could start: {why}")
}

pub fn run(args: RunArgs) -> Result<()> {
    if let Some(s) = args.seconds
        && !(s.is_finite() && s > 0.0 && s <= 1e9)
    {
        anyhow::bail!("--seconds {s}: expected a positive number of seconds");
    }
    let mut board = BoardConfig::load(&args.config)?;
    if let Some(p) = args.port {
        board.serial.port = p;
    }
    let cands = candidates(args.bundle.as_deref(), &board);
    let (pipe, fallback) = start_first(&board, &cands)?;

    let term = Arc::new(AtomicBool::new(false));
    let hup = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, term.clone()).context("installing the signal handler")?;
    }
    signal_hook::flag::register(signal_hook::consts::SIGHUP, hup.clone())
        .context("installing SIGHUP")?;

    let dev = devices::open_real(&board)?;
    let settings = pipe.settings().clone();
    let mut rt = Runtime::new(board.clone(), pipe, dev)?;
    // SIGUSR1: the flight recorder writes its ring (when `[recorder] seconds` > 0).
    signal_hook::flag::register(signal_hook::consts::SIGUSR1, rt.dump_flag())
        .context("installing SIGUSR1")?;
    rt.start()?;
    super::log_ready("bundle prepared, camera and servo link open, arm homed");
    let reloader = Reloader::spawn(
        board.clone(),
        settings,
        board.store.root.clone(),
        rt.pipeline(),
        hup,
        Duration::from_secs(1),
        ReloadOptions {
            fallback,
            fixed: args.bundle.clone(),
        },
    );
    rt.set_reloader(reloader);
    let _ = sd_notify::notify(&[NotifyState::Ready]);
    let watchdog = sd_notify::watchdog_enabled().map(|d| d / 2);
    let mut last_ping = Instant::now();
    let until = args
        .seconds
        .map(|s| rt.devices().clock.now() + Duration::from_secs_f64(s));
    log::info!("running; press a task button (Ctrl-C or SIGTERM stops)");
    let result = rt.run(
        |_| {
            if let Some(every) = watchdog
                && last_ping.elapsed() >= every
            {
                let _ = sd_notify::notify(&[NotifyState::Watchdog]);
                last_ping = Instant::now();
            }
            !term.load(Ordering::Relaxed)
        },
        until,
    );
    let _ = sd_notify::notify(&[NotifyState::Stopping]);
    let stopped = rt.stop();
    result?;
    stopped?;
    log::info!("stopped cleanly");
    Ok(())
}
