//! `tools/deploy` end to end against a real OpenSSH server on 127.0.0.1.
//!
//! The test starts `/usr/sbin/sshd -D` on a free port with a throwaway host key, a
//! throwaway user key and its own config in a temporary directory; `authorized_keys` puts
//! a directory holding the built `armpilot` first on the remote PATH (so `armpilot`
//! resolves as on a robot). A thread plays the service: it polls the store with a
//! `Watcher` and reports loads in `service-status.toml`, refusing version 0.4.0.
//!
//! Skipped, with a message, where sshd cannot start (not installed, no /run/sshd and not
//! root, ...); set `ARMPILOT_REQUIRE_SSHD=1` (CI does) to make that a failure instead.

mod common;
mod store_util;

use armpilot::store::{ServiceStatus, Store, Watcher, read_manifest};
use std::fs;
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use store_util::*;

struct Sshd {
    child: Child,
    port: u16,
    dir: PathBuf,
}

impl Drop for Sshd {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn skip(why: &str) -> Option<Sshd> {
    if std::env::var_os("ARMPILOT_REQUIRE_SSHD").is_some() {
        panic!("deploy_ssh: sshd is required (ARMPILOT_REQUIRE_SSHD) but: {why}");
    }
    eprintln!("SKIPPED deploy_ssh: {why}");
    println!("SKIPPED deploy_ssh: {why}");
    None
}

fn run(cmd: &mut Command) -> Output {
    cmd.output().unwrap_or_else(|e| panic!("{cmd:?}: {e}"))
}

fn start_sshd(dir: &Path, bindir: &Path) -> Option<Sshd> {
    let sshd = Path::new("/usr/sbin/sshd");
    if !sshd.exists() {
        return skip("/usr/sbin/sshd is not installed (Debian: apt install openssh-server)");
    }
    for tool in ["ssh", "ssh-keygen", "scp", "bash", "tar"] {
        if !run(Command::new("sh").args(["-c", &format!("command -v {tool}")]))
            .status
            .success()
        {
            return skip(&format!("{tool} is not installed"));
        }
    }
    // sshd refuses to start without its privilege-separation directory (normally made by
    // its systemd unit at boot).
    if !Path::new("/run/sshd").is_dir() && fs::create_dir_all("/run/sshd").is_err() {
        return skip("/run/sshd is missing and cannot be created (not root?)");
    }
    for key in ["host_key", "user_key"] {
        let out = run(Command::new("ssh-keygen")
            .args(["-q", "-t", "ed25519", "-N", "", "-f"])
            .arg(dir.join(key)));
        assert!(out.status.success(), "ssh-keygen: {out:?}");
    }
    let user_pub = fs::read_to_string(dir.join("user_key.pub")).unwrap();
    let path = format!("{}:/usr/local/bin:/usr/bin:/bin", bindir.display());
    fs::write(
        dir.join("authorized_keys"),
        format!("environment=\"PATH={path}\" {user_pub}"),
    )
    .unwrap();
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let d = dir.display();
    let config = format!(
        "Port {port}\nListenAddress 127.0.0.1\nHostKey {d}/host_key\nAuthorizedKeysFile {d}/authorized_keys\n\
         PermitRootLogin yes\nPubkeyAuthentication yes\nPasswordAuthentication no\n\
         KbdInteractiveAuthentication no\nUsePAM no\nStrictModes no\nPermitUserEnvironment yes\n\
         PidFile {d}/sshd.pid\nSubsystem sftp internal-sftp\nLogLevel VERBOSE\n"
    );
    fs::write(dir.join("sshd_config"), config).unwrap();
    let log = fs::File::create(dir.join("sshd.log")).unwrap();
    let child = Command::new(sshd)
        .args(["-D", "-e", "-f"])
        .arg(dir.join("sshd_config"))
        .stdin(Stdio::null())
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn();
    let mut s = match child {
        Ok(c) => Sshd {
            child: c,
            port,
            dir: dir.to_path_buf(),
        },
        Err(e) => return skip(&format!("cannot run sshd: {e}")),
    };
    let t = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        if s.child.try_wait().unwrap().is_some() || t.elapsed() > Duration::from_secs(10) {
            let log = fs::read_to_string(dir.join("sshd.log")).unwrap_or_default();
            return skip(&format!("sshd did not start: {log}"));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Some(s)
}

impl Sshd {
    /// `tools/deploy` with this server's options and a store config for the "robot".
    fn deploy(&self, config: &Path, args: &[&str]) -> (bool, String) {
        let d = &self.dir;
        let out = run(Command::new(repo().join("tools/deploy"))
            .arg("--key")
            .arg(d.join("user_key"))
            .args([
                "-o",
                &format!("Port={}", self.port),
                "-o",
                "StrictHostKeyChecking=no",
            ])
            .args([
                "-o",
                &format!("UserKnownHostsFile={}", d.join("known_hosts").display()),
            ])
            .args(["-o", "LogLevel=ERROR", "--log-dir"])
            .arg(d.join("logs"))
            .args(["--remote-opts", &format!("--config {}", config.display())])
            .args(args));
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        println!("--- tools/deploy {args:?}\n{text}");
        (out.status.success(), text)
    }
}

/// The row of the summary table for `host`.
fn row<'a>(text: &'a str, host: &str) -> &'a str {
    text.lines()
        .find(|l| l.starts_with(&format!("{host} ")))
        .unwrap_or_else(|| panic!("no row for {host}:\n{text}"))
}

/// A stand-in for the running service: reload whenever `current` changes.
fn fake_service(root: PathBuf, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let store = Store::open(&root).unwrap();
        let mut watcher = Watcher::unseen(&store);
        let mut status = ServiceStatus::new();
        while !stop.load(Ordering::Relaxed) {
            if let Some(dir) = watcher.poll() {
                let m = read_manifest(&dir, "current").unwrap();
                if m.model.version == "0.4.0" {
                    status.record_failure(
                        &dir,
                        "current-changed",
                        "simulated: controller.onnx does not load",
                    );
                } else {
                    status.record_loaded(
                        &dir,
                        &m,
                        "current-changed",
                        "swapped in at a tick boundary",
                    );
                }
                status.write(&root).unwrap();
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    })
}

#[test]
fn deploy_over_real_ssh() {
    if common::emulated() {
        // sshd would start the remote `armpilot`, a foreign-architecture binary.
        println!("SKIPPED deploy_ssh: running under an emulator (ARMPILOT_RUNNER)");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let bindir = tmp.path().join("bin");
    fs::create_dir_all(&bindir).unwrap();
    std::os::unix::fs::symlink(env!("CARGO_BIN_EXE_armpilot"), bindir.join("armpilot")).unwrap();
    let Some(sshd) = start_sshd(tmp.path(), &bindir) else {
        return;
    };

    let root = tmp.path().join("store");
    let config = tmp.path().join("board.toml");
    let sim = fs::read_to_string(repo().join("board/sim.toml")).unwrap();
    fs::write(
        &config,
        sim.replace(
            "root = \"target/sim-store\"",
            &format!("root = \"{}\"", root.display()),
        ),
    )
    .unwrap();
    let store = Store::open(&root).unwrap();
    let version = |s: &Store| assert_complete(&s.current().unwrap());
    let bundles = tmp.path().join("bundles");
    let def = default_bundle();
    let def = def.to_str().unwrap();

    // 1. Two "robots" (two names for one host, one store: installs serialise on its lock).
    let (ok, text) = sshd.deploy(
        &config,
        &[
            "--no-reload",
            "--parallel",
            "2",
            def,
            "root@127.0.0.1",
            "127.0.0.1",
        ],
    );
    assert!(ok, "{text}");
    assert!(
        row(&text, "root@127.0.0.1").contains(" OK ") && row(&text, "127.0.0.1").contains(" OK ")
    );
    assert!(text.contains("armpilot-default-0.1.0-") && text.contains("all 2 host(s) OK"));
    assert_eq!(version(&store), "0.1.0");
    assert!(sshd.dir.join("logs/127.0.0.1.log").exists());

    // 2. A corrupt bundle is refused on the robot; nothing changes, nothing is rolled back.
    let bad = variant(&bundles, "bad", "0.2.0");
    let mut g = fs::read(bad.join("golden.bin")).unwrap();
    g[7] ^= 0x40;
    fs::write(bad.join("golden.bin"), g).unwrap();
    let (ok, text) = sshd.deploy(
        &config,
        &["--no-reload", bad.to_str().unwrap(), "127.0.0.1"],
    );
    assert!(!ok);
    let r = row(&text, "127.0.0.1");
    assert!(
        r.contains("FAILED") && r.contains("install refused") && r.contains("golden.bin"),
        "{r}"
    );
    assert_eq!(version(&store), "0.1.0");
    assert!(store.previous().is_none());

    // 3. Installed, but the reload fails: that host is rolled back.
    let b = variant(&bundles, "b", "0.2.0");
    let (ok, text) = sshd.deploy(
        &config,
        &["--reload-cmd", "false", b.to_str().unwrap(), "127.0.0.1"],
    );
    assert!(!ok);
    let r = row(&text, "127.0.0.1");
    assert!(
        r.contains("ROLLED-BACK")
            && r.contains("armpilot-default-0.2.0-")
            && r.contains("reload failed"),
        "{r}"
    );
    assert_eq!(version(&store), "0.1.0");
    assert_eq!(assert_complete(&store.previous().unwrap()), "0.2.0");

    // 4. With a (fake) service: reload, wait until it reports running the new bundle.
    let stop = Arc::new(AtomicBool::new(false));
    let service = fake_service(root.clone(), stop.clone());
    let c = variant(&bundles, "c", "0.3.0");
    let (ok, text) = sshd.deploy(
        &config,
        &[
            "--reload-cmd",
            "true",
            "--wait",
            "20",
            c.to_str().unwrap(),
            "127.0.0.1",
        ],
    );
    assert!(ok, "{text}");
    assert!(row(&text, "127.0.0.1").contains("service reloaded and running it"));
    assert_eq!(version(&store), "0.3.0");

    // 5. The service fails to load the new bundle: status --wait fails, rolled back to 0.3.0.
    let d = variant(&bundles, "d", "0.4.0");
    let (ok, text) = sshd.deploy(
        &config,
        &[
            "--reload-cmd",
            "true",
            "--wait",
            "20",
            d.to_str().unwrap(),
            "127.0.0.1",
        ],
    );
    assert!(!ok);
    let r = row(&text, "127.0.0.1");
    assert!(
        r.contains("ROLLED-BACK") && r.contains("failed to load current"),
        "{r}"
    );
    assert_eq!(version(&store), "0.3.0");
    let t = Instant::now();
    let running = || {
        ServiceStatus::read(&root)
            .unwrap()
            .unwrap()
            .loaded
            .map(|l| l.version)
    };
    while running().as_deref() != Some("0.3.0") {
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "the service should be back on 0.3.0"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    stop.store(true, Ordering::Relaxed);
    service.join().unwrap();

    // 6. The binary: the .deb is copied and handed to the install command (here `cp`, not
    //    apt, so the test does not install a package on this machine), then removed.
    let deb = tmp.path().join("armpilot_0.1.0-1_arm64.deb");
    fs::write(&deb, b"!<arch>\nnot really a package\n").unwrap();
    let landed = tmp.path().join("landed");
    fs::create_dir_all(&landed).unwrap();
    let install_cmd = format!("cp -t {}", landed.display());
    let (ok, text) = sshd.deploy(
        &config,
        &[
            "--no-reload",
            "--deb",
            deb.to_str().unwrap(),
            "--deb-install-cmd",
            &install_cmd,
            "127.0.0.1",
        ],
    );
    assert!(ok, "{text}");
    assert!(
        row(&text, "127.0.0.1").contains("package installed") && text.contains("armpilot 0.1.0")
    );
    let copied: Vec<_> = fs::read_dir(&landed).unwrap().flatten().collect();
    assert_eq!(copied.len(), 1);
    assert_eq!(fs::read(copied[0].path()).unwrap(), fs::read(&deb).unwrap());
    assert!(!Path::new("/tmp").read_dir().unwrap().flatten().any(|e| {
        let n = e.file_name().to_string_lossy().into_owned();
        n.starts_with("armpilot-deploy-") && n.ends_with("armpilot_0.1.0-1_arm64.deb")
    }));
}
