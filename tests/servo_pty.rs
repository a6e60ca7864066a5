//! The SSC-32U emulator on its own, then the real serial driver (and the `armpilot servo`
//! commands) talking to it through a pseudo-terminal.

mod common;

use armpilot::clock::{Clock, MonotonicClock, SteppedClock};
use armpilot::servo::arm::Arm;
use armpilot::servo::emulator::{Emulator, PtyServer, VERSION};
use armpilot::servo::serial::SerialBus;
use armpilot::servo::{MoveStatus, ServoBus, ServoError, ServoTarget};
use std::os::fd::FromRawFd;
use std::path::Path;
use std::process::Output;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const TIMEOUT: Duration = Duration::from_millis(300);

fn stepped() -> (SteppedClock, Emulator) {
    let c = SteppedClock::new();
    let e = Emulator::new(Arc::new(c.clone()));
    (c, e)
}

fn answer(e: &mut Emulator) -> Vec<u8> {
    let mut buf = [0u8; 64];
    let n = e.read_output(&mut buf);
    buf[..n].to_vec()
}

fn target(channel: u8, pulse_us: u16) -> ServoTarget {
    ServoTarget {
        channel,
        pulse_us,
        speed_us_per_s: None,
    }
}

/// Wait (bounded) for a condition on the emulator, which runs in the pty thread.
fn eventually(emu: &Mutex<Emulator>, what: &str, f: impl Fn(&Emulator) -> bool) {
    let deadline = Instant::now() + Duration::from_secs(5);
    while !f(&emu.lock().unwrap()) {
        assert!(Instant::now() < deadline, "timed out waiting for: {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn emulator_answers_version_and_ignores_malformed_lines() {
    let (_c, mut e) = stepped();
    e.feed(b"VER\r");
    assert_eq!(answer(&mut e), format!("{VERSION}\r").as_bytes());
    e.feed(b"HELLO\r#1P\r#40P1500\r");
    assert_eq!(e.stats().malformed, 3);
    assert!(answer(&mut e).is_empty());
    e.feed(b"QP1\r");
    assert_eq!(answer(&mut e), [0], "never set: no pulse");
    e.feed(&[b'#'; 2000]);
    e.feed(b"\rQ\r");
    assert_eq!(e.stats().malformed, 4, "an overlong line is dropped whole");
    assert_eq!(answer(&mut e), b".");
    e.feed(b"#0P17\x1bVER\r");
    assert_eq!(
        answer(&mut e),
        format!("{VERSION}\r").as_bytes(),
        "ESC cancels the line"
    );
}

#[test]
fn emulator_assembles_commands_split_across_reads() {
    let (_c, mut e) = stepped();
    for chunk in [&b"#0P1"[..], b"5", b"00#1P", b"900\r", b"Q", b"P1\r"] {
        e.feed(chunk);
    }
    assert_eq!(e.pulse_at(0), Some(1500.0), "first pulse jumps");
    assert_eq!(e.pulse_at(1), Some(900.0));
    assert_eq!(answer(&mut e), [90]);
    assert_eq!(e.stats().commands, 2);
}

#[test]
fn emulator_group_move_with_time_arrives_together() {
    let (c, mut e) = stepped();
    e.feed(b"#0P1000#1P2000\r");
    e.feed(b"#0P2000#1P1500T1000\r");
    c.advance(Duration::from_millis(500));
    assert_eq!(e.pulse_at(0), Some(1500.0));
    assert_eq!(e.pulse_at(1), Some(1750.0));
    e.feed(b"Q\rQP0\r");
    assert_eq!(answer(&mut e), [b'+', 150]);
    c.advance(Duration::from_millis(500));
    e.feed(b"Q\rQP0\rQP1\r");
    assert_eq!(answer(&mut e), [b'.', 200, 150]);
}

#[test]
fn emulator_speed_and_time_take_the_slower() {
    let (c, mut e) = stepped();
    e.feed(b"#0P1000#1P1000\r");
    // Servo 0 alone at 500 µs/s: 2 s. Servo 1 has no S: jumps.
    e.feed(b"#0P2000S500\r#1P2000\r");
    c.advance(Duration::from_secs(1));
    assert_eq!((e.pulse_at(0), e.pulse_at(1)), (Some(1500.0), Some(2000.0)));
    c.advance(Duration::from_secs(1));
    assert_eq!(e.pulse_at(0), Some(2000.0));
    // T 500 but servo 0 needs 2 s at S500: the whole group takes 2 s.
    e.feed(b"#0P1000S500#1P1000T500\r");
    c.advance(Duration::from_secs(1));
    assert_eq!((e.pulse_at(0), e.pulse_at(1)), (Some(1500.0), Some(1500.0)));
    assert_eq!(e.move_status(), MoveStatus::Moving);
    c.advance(Duration::from_secs(1));
    assert_eq!(e.move_status(), MoveStatus::Done);
}

#[test]
fn emulator_stop_and_release() {
    let (c, mut e) = stepped();
    e.feed(b"#3P1000\r#3P2000T1000\r");
    c.advance(Duration::from_millis(250));
    e.feed(b"STOP 3\r");
    c.advance(Duration::from_secs(1));
    assert_eq!(e.pulse_at(3), Some(1250.0));
    e.feed(b"#3P0\r");
    assert_eq!(e.pulse_at(3), None);
    e.feed(b"QP3\r#3P1800S10\r");
    assert_eq!(answer(&mut e), [0]);
    assert_eq!(
        e.pulse_at(3),
        Some(1800.0),
        "first pulse after release jumps"
    );
    assert_eq!(e.pulse_at(40), None);
}

fn serve() -> PtyServer {
    PtyServer::spawn(Emulator::shared(Arc::new(MonotonicClock::new()))).unwrap()
}

fn open(server: &PtyServer) -> SerialBus {
    SerialBus::open_path(server.slave_path().to_str().unwrap(), 115200, TIMEOUT).unwrap()
}

#[test]
fn pty_handshake_move_and_queries() {
    let server = serve();
    let mut bus = open(&server);
    assert_eq!(bus.version().unwrap().as_str(), VERSION);
    bus.group_move(&[target(0, 1000), target(1, 2000)], None)
        .unwrap();
    assert_eq!(bus.query_pulse(0).unwrap(), 1000);
    bus.group_move(&[target(0, 2000), target(1, 1000)], Some(500))
        .unwrap();
    assert_eq!(bus.move_status().unwrap(), MoveStatus::Moving);
    let deadline = Instant::now() + Duration::from_secs(5);
    while bus.move_status().unwrap() == MoveStatus::Moving {
        assert!(Instant::now() < deadline, "move never finished");
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(
        (bus.query_pulse(0).unwrap(), bus.query_pulse(1).unwrap()),
        (2000, 1000)
    );
    bus.group_move(&[target(0, 1500)], Some(100)).unwrap();
    let mid = bus.query_pulse(0).unwrap();
    assert!((1500..=2000).contains(&mid), "{mid}");
    bus.stop(0).unwrap();
    bus.release(1).unwrap();
    assert_eq!(bus.query_pulse(1).unwrap(), 0);
}

#[test]
fn pty_driver_from_an_open_port() {
    let (master, slave) = serialport::TTYPort::pair().unwrap();
    let master =
        unsafe { std::os::fd::OwnedFd::from_raw_fd(std::os::fd::IntoRawFd::into_raw_fd(master)) };
    let emu = Emulator::shared(Arc::new(MonotonicClock::new()));
    let _server = PtyServer::serve(master, "paired-pty".into(), emu.clone()).unwrap();
    let mut bus = SerialBus::from_port(slave, "paired-pty", 115200, TIMEOUT);
    assert_eq!(bus.name(), "paired-pty");
    bus.group_move(&[target(7, 2210)], None).unwrap();
    assert_eq!(bus.query_pulse(7).unwrap(), 2210);
    assert_eq!(emu.lock().unwrap().pulse_at(7), Some(2210.0));
}

#[test]
fn pty_malformed_and_split_lines() {
    let server = serve();
    let mut bus = open(&server);
    bus.send_raw(b"#0P1\x00garbage\r").unwrap();
    bus.send_raw(b"#2P1").unwrap();
    bus.send_raw(b"700\r").unwrap();
    assert_eq!(
        bus.version().unwrap().as_str(),
        VERSION,
        "still answers after junk"
    );
    assert_eq!(bus.query_pulse(2).unwrap(), 1700);
    assert_eq!(server.emulator().lock().unwrap().stats().malformed, 1);
    let e = bus.group_move(&[target(2, 3000)], None).unwrap_err();
    assert!(matches!(e, ServoError::Invalid { .. }), "{e}");
}

#[test]
fn pty_timeout_names_the_port_when_the_board_is_silent() {
    let server = serve();
    let path = server.slave_path().display().to_string();
    let mut bus = open(&server);
    bus.version().unwrap();
    let _master = server.stop().expect("master back");
    let e = bus.version().unwrap_err();
    assert!(matches!(e, ServoError::Timeout { op: "VER", .. }), "{e}");
    assert!(e.to_string().contains(&path), "{e}");
    let e = bus.query_pulse(0).unwrap_err();
    assert!(matches!(e, ServoError::Timeout { op: "QP", .. }), "{e}");
}

#[test]
fn pty_replug_fails_then_reconnect_reopens_the_path() {
    // A udev-style stable name that follows the device across a re-plug.
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("ssc32");
    let first = serve();
    std::os::unix::fs::symlink(first.slave_path(), &link).unwrap();
    let name = link.to_str().unwrap().to_string();
    let mut bus = SerialBus::open_path(&name, 115200, TIMEOUT).unwrap();
    bus.version().unwrap();
    drop(first.stop()); // unplug: the pty is gone
    let e = bus.version().unwrap_err();
    assert!(e.is_link_failure() && e.to_string().contains(&name), "{e}");
    let second = serve();
    std::fs::remove_file(&link).unwrap();
    std::os::unix::fs::symlink(second.slave_path(), &link).unwrap();
    bus.reconnect().unwrap();
    assert_eq!(bus.version().unwrap().as_str(), VERSION);
    drop(second.stop());
    std::fs::remove_file(&link).unwrap();
    let e = bus.reconnect().unwrap_err();
    assert!(
        matches!(e, ServoError::Open { .. }) && e.to_string().contains(&name),
        "{e}"
    );
    assert!(matches!(bus.version(), Err(ServoError::Write { .. })));
}

#[test]
fn pty_arm_starts_and_commands_over_the_real_driver() {
    let server = serve();
    let cfg = armpilot::board::BoardConfig::parse(include_str!("../board/al5d.toml"), "al5d.toml")
        .unwrap();
    let mut arm = Arm::new(open(&server), cfg.arm.clone()).unwrap();
    let clock = MonotonicClock::new();
    arm.start(&clock).unwrap();
    arm.command(
        &[1600.0, 1500.0, 1250.0, 1500.0, 1350.0, f32::NAN],
        Duration::from_millis(50),
    )
    .unwrap();
    eventually(server.emulator(), "base reaches 1600", |e| {
        e.pulse_at(0) == Some(1600.0)
    });
    assert!(clock.now() < Duration::from_secs(5));
}

fn config_file(dir: &Path) -> std::path::PathBuf {
    // Faster homing than the robot's, so the tests wait less.
    let text = include_str!("../board/al5d.toml")
        .replace("home_speed_us_per_s = 300", "home_speed_us_per_s = 4000");
    let p = dir.join("al5d.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn armpilot(config: &Path, port: &Path, args: &[&str]) -> Output {
    common::armpilot()
        .args(["servo", "--config"])
        .arg(config)
        .arg("--port")
        .arg(port)
        .args(args)
        .output()
        .unwrap()
}

fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "stdout {}\nstderr {}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn cli_servo_query_jog_home_release() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_file(dir.path());
    let server = serve();
    let (emu, port) = (server.emulator().clone(), server.slave_path().to_path_buf());

    let out = ok(&armpilot(&cfg, &port, &["query"]));
    assert!(out.contains(VERSION), "{out}");
    assert!(
        out.lines()
            .any(|l| l.starts_with("gripper") && l.contains(" - ")),
        "no pulse yet:\n{out}"
    );

    let out = ok(&armpilot(&cfg, &port, &["jog", "base", "700"]));
    assert!(out.contains("base: 700"), "{out}");
    assert_eq!(emu.lock().unwrap().pulse_at(0), Some(700.0));
    assert_eq!(
        emu.lock().unwrap().pulse_at(1),
        None,
        "only the jogged joint moved"
    );

    ok(&armpilot(&cfg, &port, &["home"]));
    assert_eq!(emu.lock().unwrap().pulse_at(0), Some(1500.0));
    assert_eq!(emu.lock().unwrap().pulse_at(2), Some(1250.0));

    let out = ok(&armpilot(&cfg, &port, &["query"]));
    let elbow = out.lines().find(|l| l.starts_with("elbow")).unwrap();
    assert_eq!(
        elbow.split_whitespace().collect::<Vec<_>>(),
        ["elbow", "2", "1250", "600", "1250", "2200"]
    );

    ok(&armpilot(&cfg, &port, &["release"]));
    eventually(&emu, "all joints released", |e| {
        (0..6).all(|c| e.pulse_at(c).is_none())
    });
}

#[test]
fn cli_servo_jog_out_of_limits_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_file(dir.path());
    let server = serve();
    let port = server.slave_path().to_path_buf();
    for (joint, pulse) in [
        ("shoulder", "2300"),
        ("shoulder", "-5"),
        ("shoulder", "99999"),
    ] {
        let o = armpilot(&cfg, &port, &["jog", joint, pulse]);
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("\"shoulder\"") && err.contains("600..=2200") && err.contains(pulse),
            "{err}"
        );
    }
    let o = armpilot(&cfg, &port, &["jog", "elbo", "1500"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("joints: base, shoulder, elbow"));
    assert_eq!(
        server.emulator().lock().unwrap().stats().commands,
        0,
        "nothing reached the board"
    );
}
