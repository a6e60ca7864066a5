//! `armpilot install | rollback | status | gc | sign | keygen`: the bundle store from the
//! command line (see `armpilot::store` for what each does and why it is safe).

use anyhow::{Context, Result, bail};
use armpilot::board::BoardConfig;
use armpilot::store::{InstallOptions, ServiceStatus, Source, Store, sign, verify_bundle_dir};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

/// `println!` that ignores a closed stdout: the result has happened either way (e.g. the
/// ssh connection went away after the install activated), so it must not turn into a panic.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

/// The board config on the robot (installed by the Debian package as a conffile).
pub const DEFAULT_CONFIG: &str = "/etc/armpilot/al5d.toml";

/// Where the store is: `--store`, else `store.root` in `--config`.
#[derive(Debug, Clone, clap::Args)]
pub struct StoreArgs {
    /// Board config (store.root, store.trusted_keys, joints and limits).
    #[arg(long, default_value = DEFAULT_CONFIG)]
    pub config: PathBuf,
    /// Store root directory, overriding store.root from the config.
    #[arg(long)]
    pub store: Option<PathBuf>,
}

impl StoreArgs {
    fn board(&self) -> Result<BoardConfig> {
        Ok(BoardConfig::load(&self.config)?)
    }
    /// The store; the config is read only when `--store` is not given.
    fn open(&self) -> Result<Store> {
        let root = match &self.store {
            Some(r) => r.clone(),
            None => self.board()?.store.root,
        };
        Ok(Store::open(&root)?)
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct InstallArgs {
    #[command(flatten)]
    pub store: StoreArgs,
    /// Bundle directory, bundle tar file, or `-` for a tar on stdin.
    pub source: PathBuf,
    /// Refuse bundles larger than this many MiB in total.
    #[arg(long, default_value_t = 512)]
    pub max_size_mib: u64,
}

#[derive(Debug, Clone, clap::Args)]
pub struct RollbackArgs {
    #[command(flatten)]
    pub store: StoreArgs,
    /// Activate this installed version (a directory name from `armpilot status`)
    /// instead of `previous`.
    pub version: Option<String>,
}

#[derive(Debug, Clone, clap::Args)]
pub struct StatusArgs {
    #[command(flatten)]
    pub store: StoreArgs,
    /// Exit non-zero if there is no current bundle, its hashes do not verify, or the
    /// service reports that loading it failed.
    #[arg(long)]
    pub check: bool,
    /// Wait up to this many seconds for the running service to have loaded `current`
    /// (implies --check; fails if the service is not running or its reload failed).
    #[arg(long, value_name = "SECONDS")]
    pub wait: Option<f64>,
}

#[derive(Debug, Clone, clap::Args)]
pub struct GcArgs {
    #[command(flatten)]
    pub store: StoreArgs,
    /// Keep this many versions besides current and previous (newest first).
    #[arg(long, default_value_t = 3)]
    pub keep: usize,
}

#[derive(Debug, Clone, clap::Args)]
pub struct SignArgs {
    /// Secret key file written by `armpilot keygen`.
    #[arg(long)]
    pub key: PathBuf,
    /// Bundle directory; `manifest.sig` is written into it.
    pub bundle: PathBuf,
}

#[derive(Debug, Clone, clap::Args)]
pub struct KeygenArgs {
    /// Where to write the secret key (the public key goes to `<out>.pub`).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn install(a: InstallArgs) -> Result<()> {
    let board = a.store.board()?;
    let root = a
        .store
        .store
        .clone()
        .unwrap_or_else(|| board.store.root.clone());
    let store = Store::open(&root)?;
    let mut opts = InstallOptions::new(board, a.store.config.display().to_string());
    opts.max_bytes = a.max_size_mib.saturating_mul(1 << 20);
    let source = Source::from_arg(&a.source)?;
    let r = store
        .install(source, &opts)
        .context("install refused; the active bundle is unchanged")?;
    let how = if r.activation.changed {
        "now current"
    } else {
        "already current"
    };
    let reused = if r.reused {
        " (same bytes were already installed; re-verified)"
    } else {
        ""
    };
    say!(
        "installed {} {} as versions/{}: {how}{reused}",
        r.model_name,
        r.model_version,
        r.dir_name
    );
    if let Some(k) = &r.signed_by {
        say!("  signature: ok (key {}…)", &k[..16]);
    }
    let [rx, checked] = r.timings.map(|d| d.as_secs_f64());
    say!(
        "  received {rx:.2} s; hashes, models, golden vectors, board fit and warm-up {checked:.2} s \
         (max abs error {:.1e})",
        r.golden_max_error
    );
    if r.cleaned_staging > 0 {
        say!(
            "  removed {} stale staging dir(s) left by interrupted installs",
            r.cleaned_staging
        );
    }
    say!("current:  {}", r.activation.current);
    say!(
        "previous: {}",
        r.activation.previous.as_deref().unwrap_or("-")
    );
    say!("(the service picks it up within seconds, or now with `sudo systemctl reload armpilot`)");
    Ok(())
}

pub fn rollback(a: RollbackArgs) -> Result<()> {
    let store = a.store.open()?;
    let opts = InstallOptions::new(a.store.board()?, a.store.config.display().to_string());
    let act = store
        .rollback(a.version.as_deref(), &opts)
        .context("rollback refused; the active bundle is unchanged")?;
    say!("current:  {}", act.current);
    say!("previous: {}", act.previous.as_deref().unwrap_or("-"));
    if !act.changed {
        say!("(already current; nothing changed)");
    }
    Ok(())
}

pub fn gc(a: GcArgs) -> Result<()> {
    let store = a.store.open()?;
    let removed = store.gc(a.keep)?;
    for r in &removed {
        say!("removed {r}");
    }
    say!(
        "{} version(s) removed; kept current, previous and {} more",
        removed.len(),
        a.keep
    );
    Ok(())
}

pub fn sign(a: SignArgs) -> Result<()> {
    let public = sign::sign_bundle(&a.key, &a.bundle)?;
    say!("wrote {}", a.bundle.join(sign::SIGNATURE_FILE).display());
    say!("verifies with public key {public}");
    Ok(())
}

pub fn keygen(a: KeygenArgs) -> Result<()> {
    let public = sign::keygen(&a.out)?;
    say!(
        "secret key: {} (keep it secret, off the robots)",
        a.out.display()
    );
    say!("public key: {}.pub", a.out.display());
    say!("add to each robot's board config:\n[store]\ntrusted_keys = [\"{public}\"]");
    Ok(())
}

pub fn status(a: StatusArgs) -> Result<()> {
    if let Some(w) = a.wait
        && !(w.is_finite() && (0.0..=86_400.0).contains(&w))
    {
        anyhow::bail!("--wait {w}: expected 0..=86400 seconds");
    }
    let store = a.store.open()?;
    let check = a.check || a.wait.is_some();
    let deadline = a
        .wait
        .map(|s| Instant::now() + Duration::from_secs_f64(s.max(0.0)));
    print_store(&store)?;
    let current = store.current();
    // With --check, a damaged store fails too — after the service's state is printed
    // and judged, so the operator sees every problem at once.
    let store_problem = if check {
        match &current {
            None => Some(format!(
                "no current bundle in store {}",
                store.root().display()
            )),
            Some(cur) => {
                let name = store.link_name("current").unwrap_or_default();
                verify_bundle_dir(cur, &name)
                    .err()
                    .map(|e| format!("current bundle is damaged: {e}"))
            }
        }
    } else {
        None
    };
    let fail = |why: String| -> Result<()> {
        match &store_problem {
            Some(p) if why.is_empty() => bail!("{p}"),
            Some(p) => bail!("{why}; and {p}"),
            None => bail!("{why}"),
        }
    };
    loop {
        let (service, verdict) = match ServiceStatus::read(store.root()) {
            Ok(service) => {
                let v = judge(service.as_ref(), current.as_deref());
                (service, v)
            }
            Err(e) => {
                say!("service:     status file unreadable: {e}");
                (
                    None,
                    Verdict::Failed(format!(
                        "{e} (the service rewrites it at its next start or reload)"
                    )),
                )
            }
        };
        if deadline.is_none() || matches!(verdict, Verdict::Loaded | Verdict::Failed(_)) {
            print_service(service.as_ref());
            return match verdict {
                Verdict::Failed(why) if check => fail(why),
                Verdict::Waiting(why) if check && deadline.is_some() => fail(why),
                _ if store_problem.is_some() => fail(String::new()),
                _ => Ok(()),
            };
        }
        if deadline.is_some_and(|d| Instant::now() >= d) {
            print_service(service.as_ref());
            let why = match verdict {
                Verdict::Waiting(w) => w,
                _ => String::new(),
            };
            bail!(
                "the service has not loaded current within {:.0} s: {why}",
                a.wait.unwrap_or(0.0)
            );
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

enum Verdict {
    Loaded,
    Failed(String),
    Waiting(String),
}

/// What the status file says about the service and `current`. A service that has
/// written a status file is expected to be running: stopped, failed to start, or
/// running a fallback all fail `--check`.
fn judge(s: Option<&ServiceStatus>, current: Option<&Path>) -> Verdict {
    let Some(s) = s else {
        return Verdict::Waiting(
            "no service-status.toml: the service has not run with this store".into(),
        );
    };
    if !s.is_alive() {
        let last = match &s.last_reload {
            Some(r) if !r.ok => format!(" (its last attempt: {})", r.message),
            _ => String::new(),
        };
        return Verdict::Failed(format!(
            "the service (pid {}) is not running{last}; `systemctl status armpilot`, \
             `journalctl -u armpilot`",
            s.pid
        ));
    }
    if let Some(f) = &s.fallback {
        return Verdict::Failed(format!(
            "the service runs a FALLBACK: {f}; install a good bundle or `armpilot rollback`"
        ));
    }
    let Some(cur) = current.map(canonical) else {
        return Verdict::Waiting("no current bundle".into());
    };
    if s.loaded.as_ref().is_some_and(|l| same(&l.path, &cur)) {
        return Verdict::Loaded;
    }
    match &s.last_reload {
        Some(r) if !r.ok && same(&r.requested, &cur) => Verdict::Failed(format!(
            "the service failed to load current: {} (it keeps running the old bundle)",
            r.message
        )),
        _ => Verdict::Waiting("the service has not loaded current yet".into()),
    }
}

fn canonical(p: &Path) -> String {
    std::fs::canonicalize(p)
        .unwrap_or_else(|_| p.to_path_buf())
        .display()
        .to_string()
}

fn same(a: &str, b: &str) -> bool {
    canonical(Path::new(a)) == b
}

fn ago(t: SystemTime) -> String {
    let s = SystemTime::now()
        .duration_since(t)
        .unwrap_or_default()
        .as_secs();
    match s {
        0..120 => format!("{s} s ago"),
        120..7200 => format!("{} min ago", s / 60),
        7200..172800 => format!("{} h ago", s / 3600),
        _ => format!("{} days ago", s / 86400),
    }
}

fn ago_unix(t: u64) -> String {
    match SystemTime::UNIX_EPOCH.checked_add(Duration::from_secs(t)) {
        Some(at) => ago(at),
        None => format!("at unix time {t} (out of range)"),
    }
}

fn print_store(store: &Store) -> Result<()> {
    say!("store:       {}", store.root().display());
    let versions = store.versions()?;
    let describe = |name: Option<String>| match name {
        None => "-".to_string(),
        Some(n) => match versions.iter().find(|v| v.dir_name == n) {
            Some(v) => format!(
                "{n}  ({} {}, installed {})",
                v.model_name,
                v.model_version,
                ago(v.installed)
            ),
            None => format!("{n}  (MISSING from versions/)"),
        },
    };
    say!("current:     {}", describe(store.link_name("current")));
    say!("previous:    {}", describe(store.link_name("previous")));
    say!("installed:   {} version(s)", versions.len());
    for v in &versions {
        let tag = if v.is_current {
            "  [current]"
        } else if v.is_previous {
            "  [previous]"
        } else {
            ""
        };
        say!(
            "  {}  {} {}, {}{tag}",
            v.dir_name,
            v.model_name,
            v.model_version,
            ago(v.installed)
        );
    }
    Ok(())
}

fn print_service(s: Option<&ServiceStatus>) {
    let Some(s) = s else {
        say!("service:     no status file (not started with this store yet)");
        return;
    };
    let state = match (s.is_alive(), &s.fallback) {
        (true, None) => "running",
        (true, Some(_)) => "running a FALLBACK",
        (false, _) => "NOT RUNNING (stale status file)",
    };
    say!(
        "service:     {state} (pid {}), started {}",
        s.pid,
        ago_unix(s.started_unix)
    );
    match &s.loaded {
        Some(l) => say!(
            "loaded:      {}  ({} {}, {})",
            l.path,
            l.name,
            l.version,
            ago_unix(l.loaded_unix)
        ),
        None => say!("loaded:      nothing"),
    }
    if let Some(f) = &s.fallback {
        say!("fallback:    {f}");
    }
    if let Some(r) = &s.last_reload {
        let ok = if r.ok { "ok" } else { "FAILED" };
        say!(
            "last reload: {ok} ({}, {}): {}: {}",
            r.trigger,
            ago_unix(r.at_unix),
            r.requested,
            r.message
        );
    }
}
