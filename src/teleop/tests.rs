use super::gamepad::PadState;
use super::keyboard::{KEY_HOLD, KeyState};
use super::scripted::{Scripted, ScriptedInput};
use super::*;
use crate::servo::kinematics::JOINT_NAMES;
use evdev::{AbsoluteAxisCode as Abs, EventType, InputEvent, KeyCode as K};

fn board_arm() -> crate::servo::ArmConfig {
    // The simulated board's arm (its [arm] section; the rest of the file is not ours).
    #[derive(serde::Deserialize)]
    struct Only {
        arm: crate::servo::ArmConfig,
    }
    toml::from_str::<Only>(include_str!("../../board/sim.toml"))
        .unwrap()
        .arm
}

fn home(arm: &crate::servo::ArmConfig) -> [f32; 6] {
    JOINT_NAMES.map(|n| f32::from(arm.joints.iter().find(|j| j.name == n).unwrap().home_us))
}

fn within_limits(arm: &crate::servo::ArmConfig, p: &[f32; 6]) {
    for (i, n) in JOINT_NAMES.iter().enumerate() {
        let j = arm.joints.iter().find(|j| j.name == *n).unwrap();
        assert!(
            (f32::from(j.min_us)..=f32::from(j.max_us)).contains(&p[i]),
            "{n} {} outside {}..={}",
            p[i],
            j.min_us,
            j.max_us
        );
    }
}

const TICK: Duration = Duration::from_millis(33);

/// Run `input` for `seconds` at 30 Hz; the tips' path.
fn drive(input: &mut dyn TeleopInput, seconds: f32) -> (Vec<[f32; 3]>, Vec<Input>) {
    let arm = board_arm();
    let mut t = Teleop::new(TeleopConfig::default(), ArmModel::new(&arm), home(&arm));
    let (mut path, mut inputs) = (vec![t.target().tip], vec![]);
    let mut now = Duration::ZERO;
    while now.as_secs_f32() < seconds {
        now += TICK;
        let i = input.poll(now).unwrap();
        let p = t.step(TICK, now, &i);
        within_limits(&arm, &p);
        path.push(t.target().tip);
        inputs.push(i);
    }
    (path, inputs)
}

#[test]
fn a_gamepad_event_stream_moves_the_tip_the_way_the_sticks_point() {
    // The kernel's own events: left stick pushed forward (ABS_Y to its minimum), then
    // right stick down (ABS_RY maximum), then released; A pressed and released.
    let ev = |t, c: u16, v| InputEvent::new(t, c, v);
    let abs = EventType::ABSOLUTE.0;
    let key = EventType::KEY.0;
    let mut pad = PadState::new([(Abs::ABS_Y.0, 0, 255), (Abs::ABS_RY.0, 0, 255)]);
    let arm = board_arm();
    let mut t = Teleop::new(TeleopConfig::default(), ArmModel::new(&arm), home(&arm));
    let start = t.target().tip;
    let mut now = Duration::ZERO;
    let mut run = |pad: &mut PadState, t: &mut Teleop, ticks: usize| {
        let mut acts = vec![];
        for _ in 0..ticks {
            now += TICK;
            let i = pad.take(Some(now));
            acts.extend(i.actions.iter().copied());
            within_limits(&arm, &t.step(TICK, now, &i));
        }
        acts
    };
    pad.apply(&ev(abs, Abs::ABS_Y.0, 0));
    run(&mut pad, &mut t, 15);
    let fwd = t.target().tip;
    assert!(
        fwd[0] > start[0] + 30.0,
        "forward in x: {start:?} -> {fwd:?}"
    );
    assert!((fwd[1] - start[1]).abs() < 1.0 && (fwd[2] - start[2]).abs() < 1.0);
    pad.apply(&ev(abs, Abs::ABS_Y.0, 128)); // centred: inside the dead zone
    pad.apply(&ev(abs, Abs::ABS_RY.0, 255));
    pad.apply(&ev(key, K::BTN_SOUTH.0, 1));
    pad.apply(&ev(key, K::BTN_SOUTH.0, 0));
    let acts = run(&mut pad, &mut t, 15);
    let down = t.target().tip;
    assert!(
        down[2] < fwd[2] - 30.0 && (down[0] - fwd[0]).abs() < 1.0,
        "{fwd:?} -> {down:?}"
    );
    assert_eq!(acts, vec![Action::StartStop], "one press, one action");
    // Fingers: L closes while held.
    let open0 = t.target().opening_mm;
    pad.apply(&ev(abs, Abs::ABS_RY.0, 128));
    pad.apply(&ev(key, K::BTN_TL.0, 1));
    run(&mut pad, &mut t, 10);
    assert!(t.target().opening_mm < open0 - 5.0);
    // Unplugged (no alive time): the arm holds.
    let held = *t.target();
    pad.apply(&ev(abs, Abs::ABS_Y.0, 0));
    for _ in 0..10 {
        now += TICK;
        let i = pad.take(None);
        t.step(TICK, now, &i);
    }
    assert_eq!(*t.target(), held);
}

#[test]
fn the_arm_stops_at_the_edge_of_its_reach_and_inside_its_limits() {
    // Full speed outwards for 10 s: the tip goes as far as the arm reaches, no farther,
    // and every command stays inside the joints' limits.
    let mut input = ScriptedInput::new(vec![(
        Duration::ZERO,
        Scripted::Move([1.0, 0.3, 0.5, 0.0, 0.0], 0.0),
    )]);
    let (path, _) = drive(&mut input, 10.0);
    let last = path.last().unwrap();
    let r = (last[0].powi(2) + last[1].powi(2)).sqrt();
    assert!(r > 250.0 && r < 420.0, "tip at {last:?}");
    let n = path.len();
    assert!(
        path[n - 1] == path[n - 10],
        "stopped at the edge: {:?} {:?}",
        path[n - 10],
        path[n - 1]
    );
}

#[test]
fn silence_holds_the_arm() {
    let mut input = ScriptedInput::new(vec![
        (
            Duration::ZERO,
            Scripted::Move([0.0, 1.0, 0.0, 0.0, 0.0], 0.0),
        ),
        (Duration::from_millis(500), Scripted::Silence),
    ]);
    let (path, _) = drive(&mut input, 2.0);
    let at = |s: f32| path[(s / TICK.as_secs_f32()) as usize];
    assert!(at(0.45)[1] > path[0][1] + 20.0, "moved left");
    assert_eq!(at(1.0), at(1.9), "held after the device went silent");
}

#[test]
fn keys_move_for_a_while_repeat_continuously_and_space_stops() {
    let mut k = KeyState::default();
    let t = |ms| Duration::from_millis(ms);
    k.feed(b"w", t(0));
    assert_eq!(k.take(t(100)).velocity[0], 1.0);
    assert_eq!(
        k.take(t(0) + KEY_HOLD + t(1)).velocity[0],
        0.0,
        "a tap ends"
    );
    // Held: the terminal repeats after 500 ms, then every 33 ms; motion never gaps.
    k.feed(b"r", t(1000));
    for ms in (1500..2000).step_by(33) {
        k.feed(b"r", t(ms));
    }
    for ms in (1000..2000).step_by(10) {
        assert_eq!(k.take(t(ms)).velocity[2], 1.0, "at {ms} ms");
    }
    k.feed(b" ", t(2000));
    assert_eq!(k.take(t(2001)).velocity, [0.0; 5]);
    // Arrows, actions, Ctrl-C.
    k.feed(b"\x1b[D", t(3000));
    assert_eq!(k.take(t(3001)).velocity[1], 1.0);
    k.feed(b"\r3y\x7fn\x03", t(3100));
    let i = k.take(t(3101));
    assert_eq!(
        i.actions.as_slice(),
        [
            Action::StartStop,
            Action::Task(3),
            Action::MarkSuccess,
            Action::Discard,
            Action::MarkFailure,
            Action::Quit
        ]
    );
    assert_eq!(k.take(t(3102)).actions.len(), 0, "actions are taken once");
}

#[cfg(feature = "sim")]
#[test]
fn the_keyboard_reads_a_terminal_in_raw_mode_and_restores_it() {
    // A pseudo-terminal stands in for the SSH session's terminal, cooked as a shell
    // leaves it.
    use std::os::fd::AsRawFd;
    let (master, slave) = crate::servo::emulator::open_pty().unwrap();
    let mut master = std::fs::File::from(master);
    let slave = slave.to_str().unwrap().to_string();
    {
        let f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&slave)
            .unwrap();
        let mut t = termios_of(&slave);
        t.c_lflag |= libc::ICANON | libc::ECHO;
        // SAFETY: tcsetattr on a descriptor we own with a struct tcgetattr filled.
        assert_eq!(
            unsafe { libc::tcsetattr(f.as_raw_fd(), libc::TCSANOW, &t) },
            0
        );
    }
    let before = termios_of(&slave);
    assert_ne!(before.c_lflag & libc::ICANON, 0);
    {
        let mut kb = keyboard::Keyboard::open(Some(std::path::Path::new(&slave))).unwrap();
        assert_eq!(
            termios_of(&slave).c_lflag & libc::ICANON,
            0,
            "raw: no line buffering"
        );
        use std::io::Write;
        master.write_all(b"ws\r").unwrap();
        master.flush().unwrap();
        std::thread::sleep(Duration::from_millis(50));
        let i = kb.poll(Duration::from_secs(1)).unwrap();
        assert_eq!(i.velocity[0], -1.0, "the last of w, s wins");
        assert_eq!(i.actions.as_slice(), [Action::StartStop]);
        // Nothing typed: no block, no actions.
        assert!(kb.poll(Duration::from_secs(2)).unwrap().actions.is_empty());
    }
    assert_eq!(
        termios_of(&slave).c_lflag,
        before.c_lflag,
        "restored on drop"
    );
}

fn termios_of(path: &str) -> libc::termios {
    use std::os::fd::AsRawFd;
    let f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)
        .unwrap();
    // SAFETY: tcgetattr into a zeroed struct on a descriptor we own.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        assert_eq!(libc::tcgetattr(f.as_raw_fd(), &mut t), 0);
        t
    }
}

#[test]
fn a_keyboard_that_is_not_a_terminal_is_a_clear_error() {
    let e = keyboard::Keyboard::open(Some(std::path::Path::new("/dev/null")))
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("/dev/null") && e.contains("not a terminal"),
        "{e}"
    );
}

#[test]
fn the_teleop_section_is_checked_by_field() {
    let bad = TeleopSection {
        speed_mm_s: 0.0,
        ..TeleopSection::default()
    };
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("teleop.speed_mm_s")
    );
    let bad = TeleopSection {
        hold_after_ms: 10,
        ..TeleopSection::default()
    };
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("teleop.hold_after_ms")
    );
    let c = TeleopSection::default().config();
    assert_eq!(c.hold_after, Duration::from_millis(500));
}

#[test]
fn a_pose_outside_the_workspace_is_kept_and_only_left_inwards() {
    // What `record --assist` hands over: the policy may have put the tip outside the box.
    let arm = board_arm();
    let t = Teleop::new(TeleopConfig::default(), ArmModel::new(&arm), home(&arm));
    let x0 = t.target().tip[0];
    let cfg = TeleopConfig {
        workspace: [0.0, -300.0, -50.0, x0 - 40.0, 300.0, 400.0],
        ..TeleopConfig::default()
    };
    let mut t = Teleop::new(cfg, ArmModel::new(&arm), home(&arm));
    let go = |v: [f32; 5]| Input {
        velocity: v,
        last_event: Some(Duration::ZERO),
        ..Default::default()
    };
    let start = t.step(TICK, Duration::ZERO, &go([0.0, 0.05, 0.0, 0.0, 0.0]));
    assert!((t.target().tip[0] - x0).abs() < 1e-3, "pulled into the box");
    within_limits(&arm, &start);
    for _ in 0..10 {
        t.step(TICK, Duration::ZERO, &go([1.0, 0.0, 0.0, 0.0, 0.0]));
    }
    assert!(t.target().tip[0] <= x0 + 1e-3, "moved further out");
    for _ in 0..10 {
        t.step(TICK, Duration::ZERO, &go([-1.0, 0.0, 0.0, 0.0, 0.0]));
    }
    assert!(t.target().tip[0] < x0 - 10.0, "could not move back in");
}
