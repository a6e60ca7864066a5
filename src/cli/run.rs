//! `armpilot run`: the service on the robot.
//!
//! Loads the board config and the bundle (`--bundle`, else the store's `current`, else
//! `control.bundle`, else the packaged default), opens the real devices, starts (camera,
//! warm-up, homing), tells systemd `READY=1`, then ticks until SIGINT/SIGTERM, when it
//! homes (and releases if configured) and exits 0. SIGHUP, or `current` changing in the
//! store, reloads the bundle off the control thread (see `runtime::reload`).
//! `WATCHDOG=1` is sent every half watchdog period while ticks complete; a hung loop is
//! restarted by systemd (`WatchdogSec` in board/armpilot.service).

use crate::cli::model::default_bundle_dir;
use anyhow::{Context, Result};
use armpilot::board::BoardConfig;
use armpilot::pipeline::{self, Origin};
use armpilot::runtime::reload::Reloader;
use armpilot::runtime::{Runtime, devices};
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

/// Which bundle to run, and where it comes from (which decides whether its signature
/// is checked: see `pipeline::Origin`).
pub fn choose_bundle(arg: Option<&Path>, board: &BoardConfig) -> (PathBuf, Origin) {
    if let Some(b) = arg {
        return (b.to_path_buf(), Origin::CommandLine);
    }
    if let Some(current) = armpilot::store::Store::open(&board.store.root)
        .ok()
        .and_then(|s| s.current())
    {
        return (current, Origin::Store);
    }
    if let Some(b) = &board.control.bundle {
        return (b.clone(), Origin::BoardConfig);
    }
    (default_bundle_dir(), Origin::Packaged)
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
    let (dir, origin) = choose_bundle(args.bundle.as_deref(), &board);
    log::info!("bundle {} ({})", dir.display(), origin.describe());
    let pipe = pipeline::prepare(&board, &dir, origin)
        .with_context(|| format!("bundle {}", dir.display()))?;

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
    rt.start()?;
    let reloader = Reloader::spawn(
        board.clone(),
        settings,
        board.store.root.clone(),
        rt.pipeline(),
        hup,
        Duration::from_secs(1),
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
