//! The safety stage (property tests) and the arm over the emulated SSC-32U: homing, clamping,
//! link loss and recovery, no allocation per tick.

use armpilot::alloc_probe::{AllocCounts, CountingAlloc};
use armpilot::board::BoardConfig;
use armpilot::clock::{Clock, SteppedClock};
use armpilot::servo::arm::{Arm, ArmState};
use armpilot::servo::emulator::{Emulator, SimBus};
use armpilot::servo::safety::SafetyStage;
use armpilot::servo::{ArmConfig, MoveStatus, ServoBus, ServoError};
use proptest::prelude::*;
use std::sync::{Arc, Mutex};
use std::time::Duration;

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

/// The tests' tick: a model's 4 Hz.
const TICK: Duration = Duration::from_millis(250);

/// board/sim.toml's arm at 480 µs/s: 120 µs a 250 ms tick, so that a step from home is
/// limited (the shipped 3600 µs/s allows 900 µs a tick, most of a joint's range).
fn arm_config() -> ArmConfig {
    let mut arm = BoardConfig::parse(include_str!("../board/sim.toml"), "board/sim.toml")
        .unwrap()
        .arm;
    arm.max_speed_us_per_s = 480;
    arm
}

fn sim() -> (SteppedClock, Arc<Mutex<Emulator>>, Arm<SimBus>) {
    let clock = SteppedClock::new();
    let emu = Emulator::shared(Arc::new(clock.clone()));
    let arm = Arm::new(SimBus::new(emu.clone()), arm_config()).unwrap();
    (clock, emu, arm)
}

fn pulses(emu: &Mutex<Emulator>, cfg: &ArmConfig) -> Vec<Option<f32>> {
    let e = emu.lock().unwrap();
    cfg.joints.iter().map(|j| e.pulse_at(j.channel)).collect()
}

fn any_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        Just(f32::NAN),
        Just(f32::INFINITY),
        Just(f32::NEG_INFINITY),
        Just(f32::MAX),
        Just(f32::MIN),
        Just(-0.0f32),
        any::<f32>(),
        -1e6f32..1e6f32,
        0.0f32..3000.0f32,
    ]
}

proptest! {
    #[test]
    fn safety_output_within_limits_and_step(
        desired in proptest::collection::vec(any_f32(), 6),
        last_frac in proptest::collection::vec(0.0f32..=1.0, 6),
    ) {
        let cfg = arm_config();
        let s = SafetyStage::new(&cfg).unwrap();
        let last: Vec<u16> = cfg.joints.iter().zip(&last_frac)
            .map(|(j, f)| j.min_us + ((j.max_us - j.min_us) as f32 * f) as u16)
            .collect();
        let mut out = [0u16; 6];
        s.apply(&desired, &last, &mut out, TICK).unwrap();
        for i in 0..6 {
            let j = &cfg.joints[i];
            prop_assert!((j.min_us..=j.max_us).contains(&out[i]), "joint {i}: {} outside limits", out[i]);
            prop_assert!(out[i].abs_diff(last[i]) <= s.max_step_us(TICK), "joint {i}: step {} -> {}", last[i], out[i]);
            if !desired[i].is_finite() {
                prop_assert_eq!(out[i], last[i]);
            }
        }
    }

    #[test]
    fn safety_reaches_any_in_range_target_step_by_step(target in 600.0f32..2200.0, start in 600u16..2200) {
        let cfg = arm_config();
        let s = SafetyStage::new(&cfg).unwrap();
        let mut last = [start; 6];
        let mut out = [0u16; 6];
        for _ in 0..20 {
            s.apply(&[target; 6], &last, &mut out, TICK).unwrap();
            last = out;
        }
        prop_assert!((f32::from(last[1]) - target).abs() <= 0.5);
    }
}

#[test]
fn start_handshakes_and_homes_slowly() {
    let (clock, emu, mut arm) = sim();
    let cfg = arm_config();
    // The board already holds the arm away from home (as after a previous run).
    arm.bus_mut()
        .group_move(
            &[armpilot::servo::ServoTarget {
                channel: 0,
                pulse_us: 900,
                speed_us_per_s: None,
            }],
            None,
        )
        .unwrap();
    {
        let mut e = emu.lock().unwrap();
        e.feed(b"#1P2100#2P1250#3P1500#4P1350#5P1600\r");
    }
    let t0 = clock.now();
    arm.start(&clock).unwrap();
    assert_eq!(arm.state(), ArmState::Ready);
    assert_eq!(arm.firmware_version(), "SSC32-V2.50USB");
    let home: Vec<Option<f32>> = cfg
        .joints
        .iter()
        .map(|j| Some(f32::from(j.home_us)))
        .collect();
    assert_eq!(pulses(&emu, &cfg), home);
    // 600 µs at 300 µs/s: homing took about 2 s of (simulated) time, not a jump.
    let took = clock.now() - t0;
    assert!(
        took >= Duration::from_millis(1900) && took < Duration::from_millis(2500),
        "{took:?}"
    );
    let homes: Vec<u16> = cfg.joints.iter().map(|j| j.home_us).collect();
    assert_eq!(arm.last_commanded(), homes.as_slice());
}

#[test]
fn start_from_unpowered_board_jumps_home() {
    let (clock, emu, mut arm) = sim();
    arm.start(&clock).unwrap();
    assert_eq!(emu.lock().unwrap().pulse_at(0), Some(1500.0));
    assert!(clock.now() < Duration::from_millis(100));
}

#[test]
fn command_clamps_limits_and_step_and_uses_period() {
    let (clock, emu, mut arm) = sim();
    arm.start(&clock).unwrap();
    let n_before = emu.lock().unwrap().stats().moves;
    arm.command(
        &[f32::NAN, 9999.0, -5.0, 1550.0, 1350.0, f32::INFINITY],
        TICK,
    )
    .unwrap();
    // base holds, shoulder +120, elbow -120, wrist +50.
    assert_eq!(arm.last_commanded(), &[1500, 1620, 1130, 1550, 1350, 1600]);
    let r = arm.last_safety_report();
    assert_eq!((r.non_finite, r.clamped, r.rate_limited), (2, 2, 2));
    let e = emu.lock().unwrap();
    assert_eq!(e.stats().moves, n_before + 1, "one group move per tick");
    assert_eq!(
        e.last_command(),
        b"#0P1500#1P1620#2P1130#3P1550#4P1350#5P1600T250"
    );
    drop(e);
    clock.advance(Duration::from_millis(125));
    let mid = emu.lock().unwrap().pulse_at(1).unwrap();
    assert!(
        (mid - 1560.0).abs() < 1.0,
        "halfway through the tick: {mid}"
    );
}

#[test]
fn command_before_start_is_refused() {
    let (_clock, emu, mut arm) = sim();
    let e = arm.command(&[1500.0; 6], TICK).unwrap_err();
    assert!(matches!(e, ServoError::NotStarted { .. }), "{e}");
    assert!(matches!(
        arm.command(&[1500.0; 3], TICK),
        Err(ServoError::NotStarted { .. })
    ));
    assert_eq!(emu.lock().unwrap().stats().moves, 0);
}

#[test]
fn wrong_joint_count_is_an_error_not_a_panic() {
    let (clock, _emu, mut arm) = sim();
    arm.start(&clock).unwrap();
    assert!(matches!(
        arm.command(&[1500.0; 5], TICK),
        Err(ServoError::Invalid { .. })
    ));
    assert_eq!(arm.state(), ArmState::Ready);
}

#[test]
fn link_down_refuses_then_recovers_and_rehomes_before_commands() {
    let (clock, emu, mut arm) = sim();
    arm.set_reconnect_interval(Duration::from_millis(1000));
    arm.start(&clock).unwrap();
    for _ in 0..5 {
        arm.command(&[2400.0, 1500.0, 1250.0, 1500.0, 1350.0, 1600.0], TICK)
            .unwrap();
        clock.advance(Duration::from_millis(250));
    }
    assert_eq!(arm.last_commanded()[0], 2100);
    let link = arm.bus().link();
    link.set_link_down(true);
    let e = arm
        .command(&[2400.0, 1500.0, 1250.0, 1500.0, 1350.0, 1600.0], TICK)
        .unwrap_err();
    assert!(matches!(e, ServoError::Write { .. }), "{e}");
    assert_eq!(arm.state(), ArmState::LinkDown);
    let moves = emu.lock().unwrap().stats().moves;
    let e = arm.command(&[1500.0; 6], TICK).unwrap_err();
    assert!(matches!(e, ServoError::LinkDown { .. }), "{e}");
    assert!(e.to_string().contains("ssc32-emulator"), "{e}");
    assert!(!arm.try_recover(&clock).unwrap(), "cable still out");
    link.set_link_down(false);
    assert!(
        !arm.try_recover(&clock).unwrap(),
        "within the reconnect interval"
    );
    assert!(matches!(
        arm.command(&[1500.0; 6], TICK),
        Err(ServoError::LinkDown { .. })
    ));
    assert_eq!(
        emu.lock().unwrap().stats().moves,
        moves,
        "nothing written while down"
    );
    clock.advance(Duration::from_millis(1000));
    assert!(arm.try_recover(&clock).unwrap());
    assert_eq!(arm.state(), ArmState::Ready);
    // Re-homed slowly (base 2100 → 1500) before the next command is obeyed.
    assert_eq!(emu.lock().unwrap().pulse_at(0), Some(1500.0));
    assert_eq!(emu.lock().unwrap().move_status(), MoveStatus::Done);
    arm.command(&[2400.0, 1500.0, 1250.0, 1500.0, 1350.0, 1600.0], TICK)
        .unwrap();
    assert_eq!(
        arm.last_commanded()[0],
        1620,
        "step limit from home, not from before the loss"
    );
}

#[test]
fn replug_between_two_calls_still_needs_reconnect() {
    let (clock, _emu, mut arm) = sim();
    arm.start(&clock).unwrap();
    let link = arm.bus().link();
    link.set_link_down(true);
    link.set_link_down(false);
    assert!(matches!(
        arm.command(&[1500.0; 6], TICK),
        Err(ServoError::Write { .. })
    ));
    assert!(arm.try_recover(&clock).unwrap());
    arm.command(&[1500.0; 6], TICK).unwrap();
}

#[test]
fn deaf_board_fails_handshake_with_a_timeout_naming_the_port() {
    let (clock, emu, mut arm) = sim();
    emu.lock().unwrap().set_deaf(true);
    let e = arm.start(&clock).unwrap_err();
    assert!(matches!(e, ServoError::Timeout { op: "VER", .. }), "{e}");
    assert!(e.to_string().contains("ssc32-emulator"), "{e}");
    assert_eq!(arm.state(), ArmState::Disconnected);
    assert!(!arm.try_recover(&clock).unwrap(), "still deaf");
    emu.lock().unwrap().set_deaf(false);
    clock.advance(Duration::from_secs(1));
    assert!(
        arm.try_recover(&clock).unwrap(),
        "a failed start is retried"
    );
    arm.command(&[1500.0; 6], TICK).unwrap();
}

#[test]
fn try_recover_homes_a_released_arm() {
    let (clock, emu, mut arm) = sim();
    arm.start(&clock).unwrap();
    arm.release().unwrap();
    assert!(arm.try_recover(&clock).unwrap());
    assert_eq!(emu.lock().unwrap().pulse_at(5), Some(1600.0));
    assert!(arm.is_ready());
}

#[test]
fn jog_clamps_and_moves_slowly_and_release_goes_limp() {
    let (clock, emu, mut arm) = sim();
    arm.start(&clock).unwrap();
    let t0 = clock.now();
    let got = arm
        .jog(arm.joint_index("elbow").unwrap(), 2500, &clock)
        .unwrap();
    assert_eq!(got, 2200);
    assert!(
        clock.now() - t0 >= Duration::from_millis(3000),
        "950 µs at 300 µs/s"
    );
    assert_eq!(emu.lock().unwrap().pulse_at(2), Some(2200.0));
    assert_eq!(emu.lock().unwrap().pulse_at(0), Some(1500.0));
    assert!(matches!(
        arm.jog(9, 1500, &clock),
        Err(ServoError::UnknownJoint { .. })
    ));
    arm.release().unwrap();
    assert!((0..6).all(|c| emu.lock().unwrap().pulse_at(c).is_none()));
    assert!(matches!(
        arm.command(&[1500.0; 6], TICK),
        Err(ServoError::NotStarted { .. })
    ));
    arm.shutdown(&clock).unwrap();
    assert_eq!(emu.lock().unwrap().pulse_at(5), Some(1600.0));
}

#[test]
fn shutdown_releases_only_when_configured() {
    let clock = SteppedClock::new();
    let emu = Emulator::shared(Arc::new(clock.clone()));
    let mut cfg = arm_config();
    cfg.release_on_shutdown = true;
    let mut arm = Arm::new(SimBus::new(emu.clone()), cfg).unwrap();
    arm.start(&clock).unwrap();
    arm.command(&[1600.0; 6], TICK).unwrap();
    arm.shutdown(&clock).unwrap();
    assert_eq!(emu.lock().unwrap().pulse_at(0), None);
}

#[test]
fn command_allocates_nothing() {
    let (clock, _emu, mut arm) = sim();
    arm.start(&clock).unwrap();
    let desired = [1600.0f32, 1400.0, f32::NAN, 1500.0, 1300.0, 5000.0];
    arm.command(&desired, TICK).unwrap();
    let before = AllocCounts::now();
    for _ in 0..20 {
        arm.command(&desired, TICK).unwrap();
        clock.advance(Duration::from_millis(250));
    }
    assert_eq!(AllocCounts::now().since(before).ours, 0);
}
