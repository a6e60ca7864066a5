//! `armpilot run --config …` as on the robot, against the SSC-32U emulator on a
//! pseudo-terminal: replay camera, FIFO buttons. A press runs the task; SIGTERM homes the
//! arm and exits 0.

mod common;
mod store_util;

use armpilot::clock::{Clock, MonotonicClock};
use armpilot::servo::emulator::{Emulator, PtyServer};
use std::io::Write;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

fn wait_for(what: &str, secs: u64, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(
            t.elapsed() < Duration::from_secs(secs),
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn run_homes_obeys_a_press_and_stops_cleanly_on_sigterm() {
    let tmp = tempfile::tempdir().unwrap();
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let emu: Arc<Mutex<Emulator>> = Emulator::shared(clock);
    let server = PtyServer::spawn(emu.clone()).unwrap();
    let port = server.slave_path().display().to_string();
    let (cfg_path, fifo) = common::robot_board(tmp.path(), &port);
    let bundle = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/seeded");
    let mut child = common::armpilot()
        .args(["run", "--config"])
        .arg(&cfg_path)
        .arg("--bundle")
        .arg(&bundle)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let moves = || emu.lock().unwrap().stats().moves;
    // Start-up: handshake and the slow home move.
    wait_for("the homing move", 60, || {
        if let Some(s) = child.try_wait().unwrap() {
            let mut log = String::new();
            std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut log).unwrap();
            panic!("armpilot run exited early ({s:?}):\n{log}");
        }
        moves() >= 1
    });
    let homed = moves();
    // A press on the FIFO (key 1 = task 0): the model drives the arm, one move per tick.
    let mut f = std::fs::OpenOptions::new().write(true).open(&fifo).unwrap();
    writeln!(f, "1").unwrap();
    drop(f);
    wait_for("model commands", 60, || moves() >= homed + 6);
    let last = emu.lock().unwrap().last_command().to_vec();
    let line = String::from_utf8_lossy(&last).to_string();
    assert!(
        line.contains("T250"),
        "group moves carry T = the 4 Hz period: {line:?}"
    );
    // SIGHUP with --bundle reloads that bundle (it used to be ignored without a word).
    unsafe { libc::kill(child.id() as i32, libc::SIGHUP) };
    let status_file = tmp.path().join("store/service-status.toml");
    wait_for("the SIGHUP reload", 60, || {
        std::fs::read_to_string(&status_file).is_ok_and(|s| s.contains("trigger = \"sighup\""))
    });
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "armpilot did not exit after SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut log = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut log).unwrap();
    assert!(status.success(), "exit {status:?}\n{log}");
    assert!(
        log.contains("task 1 started")
            && log.contains("SIGHUP: reloading")
            && log.contains("stopped cleanly"),
        "{log}"
    );
    let board =
        armpilot::board::BoardConfig::parse(include_str!("../board/al5d.toml"), "al5d.toml")
            .unwrap();
    wait_for("the arm at home", 10, || {
        let e = emu.lock().unwrap();
        board
            .arm
            .joints
            .iter()
            .all(|j| e.pulse_at(j.channel) == Some(f32::from(j.home_us)))
    });
    // The service reported what it loaded.
    let status = std::fs::read_to_string(tmp.path().join("store/service-status.toml")).unwrap();
    assert!(status.contains("armpilot-default"), "{status}");
}

/// `armpilot status --check` against the store of the board at `cfg`.
fn status_check(cfg: &Path) -> std::process::Output {
    common::armpilot()
        .args(["status", "--check", "--config"])
        .arg(cfg)
        .output()
        .unwrap()
}

#[test]
fn pty_run_falls_back_to_previous_when_current_cannot_start_and_status_check_says_so() {
    let tmp = tempfile::tempdir().unwrap();
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let emu: Arc<Mutex<Emulator>> = Emulator::shared(clock);
    let server = PtyServer::spawn(emu.clone()).unwrap();
    let port = server.slave_path().display().to_string();
    let (cfg_path, _fifo) = common::robot_board(tmp.path(), &port);
    let board = armpilot::board::BoardConfig::load(&cfg_path).unwrap();
    let root = tmp.path().join("store");
    let store = armpilot::store::Store::create(&root).unwrap();
    let o = armpilot::store::InstallOptions::new(board, cfg_path.display().to_string());
    for b in [
        store_util::copy_bundle(tmp.path(), "a"),
        store_util::variant(tmp.path(), "b", "0.2.0"),
    ] {
        store.install(armpilot::store::Source::Dir(b), &o).unwrap();
    }
    // `current` (0.2.0) damaged on disk after it was installed.
    std::fs::write(store.current().unwrap().join("controller.onnx"), b"torn").unwrap();

    let mut child = common::armpilot()
        .args(["run", "--config"])
        .arg(&cfg_path)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    wait_for("the homing move", 60, || {
        assert!(
            child.try_wait().unwrap().is_none(),
            "run exited instead of falling back"
        );
        emu.lock().unwrap().stats().moves >= 1
    });
    // The status file is rewritten when the service state settles, which may come just
    // after the first move: wait for it to name the loaded bundle.
    wait_for("the status to name the loaded bundle", 30, || {
        armpilot::store::ServiceStatus::read(&root)
            .ok()
            .flatten()
            .is_some_and(|st| st.loaded.is_some())
    });
    let st = armpilot::store::ServiceStatus::read(&root)
        .unwrap()
        .unwrap();
    assert_eq!(
        st.loaded.as_ref().unwrap().version,
        "0.1.0",
        "previous runs"
    );
    let why = st
        .fallback
        .clone()
        .expect("the fallback is in the status file");
    assert!(
        why.contains("store previous") && why.contains("controller.onnx"),
        "{why}"
    );
    let out = status_check(&cfg_path);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("FALLBACK"), "{err}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("running a FALLBACK"));

    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = child.wait().unwrap();
    let mut log = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut log).unwrap();
    assert!(status.success(), "{log}");
    assert!(
        log.contains("ERROR") && log.contains("FALLBACK") && log.contains("store current"),
        "the fallback is logged at ERROR: {log}"
    );
    // Stopped: --check fails (the service is not running), not "ok, stale".
    let out = status_check(&cfg_path);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("not running"),
        "{err}"
    );
}

#[test]
fn run_that_can_start_nothing_exits_1_and_status_check_fails_with_the_reason() {
    let tmp = tempfile::tempdir().unwrap();
    let (cfg_path, _fifo) = common::robot_board(tmp.path(), "/dev/null");
    let out = common::armpilot()
        .args(["run", "--config"])
        .arg(&cfg_path)
        .arg("--bundle")
        .arg(tmp.path().join("no-such-bundle"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("no bundle could start") && err.contains("no-such-bundle"),
        "{err}"
    );
    let out = status_check(&cfg_path);
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && e.contains("not running") && e.contains("no bundle could start"),
        "{e}"
    );
}
