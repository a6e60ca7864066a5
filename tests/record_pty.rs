//! `armpilot record` on the robot, teleoperated from the keyboard of a terminal (a pty
//! standing in for the SSH session), against the SSC-32U emulator on another pty.

mod common;

use armpilot::clock::{Clock, MonotonicClock};
use armpilot::servo::emulator::{Emulator, PtyServer, open_pty};
use std::io::Write;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[test]
fn pty_record_by_keyboard_keeps_a_marked_episode() {
    let tmp = tempfile::tempdir().unwrap();
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
    let emu: Arc<Mutex<Emulator>> = Emulator::shared(clock);
    let server = PtyServer::spawn(emu.clone()).unwrap();
    let (cfg, _fifo) = common::robot_board(tmp.path(), &server.slave_path().display().to_string());
    let (master, tty) = open_pty().unwrap();
    let mut keys = std::fs::File::from(master);
    let out = tmp.path().join("demos");
    let mut child = common::armpilot()
        .args(["record", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .arg("--keyboard")
        .arg(&tty)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let moves = || emu.lock().unwrap().stats().moves;
    let t = Instant::now();
    while moves() < 1 {
        assert!(child.try_wait().unwrap().is_none(), "record exited early");
        assert!(t.elapsed() < Duration::from_secs(60), "no homing move");
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    // Enter starts an episode; w (held: repeated) moves the gripper away; y marks it a
    // success and ends it; Esc quits.
    keys.write_all(b"\r").unwrap();
    for _ in 0..30 {
        keys.write_all(b"w").unwrap();
        std::thread::sleep(Duration::from_millis(33));
    }
    keys.write_all(b"y").unwrap();
    std::thread::sleep(Duration::from_millis(300));
    keys.write_all(b"\x1b").unwrap();
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "record did not quit on Esc"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut log = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut log).unwrap();
    assert!(status.success(), "{status:?}\n{log}");
    assert!(log.contains("episode 000000 kept"), "{log}");
    let ds = armpilot::dataset::Dataset::open(&out).unwrap();
    assert_eq!(ds.episodes().unwrap(), vec![0]);
    assert_eq!(armpilot::dataset::check(&out).unwrap(), 1);
    let ep = armpilot::dataset::read_episode(ds.meta(), &ds.episode_dir(0)).unwrap();
    assert_eq!(ep.meta.outcome, armpilot::dataset::Outcome::Success);
    assert_eq!(ep.meta.source, "teleop");
    assert!(ep.steps.len() > 10, "{} steps", ep.steps.len());
    // The shoulder/elbow moved: the gripper went forward.
    let (a, b) = (&ep.steps[0].pulses, &ep.steps.last().unwrap().pulses);
    assert!(
        a.iter().zip(b).any(|(x, y)| x.abs_diff(*y) > 30),
        "{a:?} -> {b:?}"
    );
}
