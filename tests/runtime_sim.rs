//! The whole loop on the simulated board, faster than real time: task press → running →
//! commands within limits every tick → stop → home; camera stall; serial link drop;
//! the per-task time limit; overruns; live reload.

use armpilot::board::BoardConfig;
use armpilot::buttons::ButtonEvent;
use armpilot::camera::{Camera, CameraError, CameraStats, FrameBuf, FrameMeta};
use armpilot::clock::{Clock, SteppedClock};
use armpilot::pipeline::{self, Origin, Pipeline};
use armpilot::runtime::simboard::{SimBoard, open_sim, sim_board_config};
use armpilot::runtime::state::{FaultKind, StopReason, TaskState};
use armpilot::runtime::{Devices, Runtime, TickOutcome};
use std::path::Path;
use std::time::Duration;

fn secs(s: f64) -> Duration {
    Duration::from_secs_f64(s)
}

/// The seeded bundle made ready for `board`.
fn pipeline(board: &BoardConfig) -> Pipeline {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/seeded");
    pipeline::prepare(board, &dir, Origin::CommandLine).unwrap()
}

fn start(board: BoardConfig, presses: &[(Duration, ButtonEvent)]) -> (Runtime, SimBoard) {
    let (dev, sim) = open_sim(&board, presses, false).unwrap();
    let pipe = pipeline(&board);
    let mut rt = Runtime::new(board, pipe, dev).unwrap();
    rt.start().unwrap();
    (rt, sim)
}

/// Tick until the clock reaches `until`, checking the safety invariants after each tick.
fn run_until(rt: &mut Runtime, until: Duration) -> Vec<(Duration, TickOutcome)> {
    let mut log = vec![];
    let clock = rt.devices().clock.clone();
    let mut last: Vec<u16> = rt.devices().arm.last_commanded().to_vec();
    while clock.now() < until {
        let t = clock.now();
        let o = rt.tick().unwrap();
        let cfg = rt.board().arm.clone();
        // the top speed over this tick's period (the safety stage's rule, written again)
        let period = rt.settings().period.as_secs_f64();
        let max_step = (f64::from(cfg.max_speed_us_per_s) * period)
            .round()
            .max(1.0) as i32;
        let now: Vec<u16> = rt.devices().arm.last_commanded().to_vec();
        if o == TickOutcome::Commanded {
            for (i, j) in cfg.joints.iter().enumerate() {
                assert!(
                    (j.min_us..=j.max_us).contains(&now[i]),
                    "{} commanded {} outside {}..{}",
                    j.name,
                    now[i],
                    j.min_us,
                    j.max_us
                );
                let step = (i32::from(now[i]) - i32::from(last[i])).abs();
                assert!(step <= max_step, "{} stepped {step} µs in one tick", j.name);
            }
        } else if matches!(o, TickOutcome::Stopped(_))
            || (o == TickOutcome::Idle
                && log
                    .last()
                    .is_some_and(|e: &(Duration, TickOutcome)| e.1 == TickOutcome::LinkDown))
        {
            // A stop, or the recovery after a lost link, homes the arm (slowly).
            let home: Vec<u16> = cfg.joints.iter().map(|j| j.home_us).collect();
            assert_eq!(now, home, "a {o:?} tick homes the arm");
        } else {
            assert_eq!(now, last, "a {o:?} tick must not move the arm");
        }
        last = now;
        log.push((t, o));
        clock.sleep_until(rt.next_deadline());
    }
    log
}

fn count(log: &[(Duration, TickOutcome)], o: TickOutcome) -> usize {
    log.iter().filter(|e| e.1 == o).count()
}

fn assert_home(rt: &Runtime, sim: &SimBoard) {
    for j in &rt.board().arm.joints {
        assert_eq!(
            sim.pulse(j.channel),
            Some(f32::from(j.home_us)),
            "{} is not home",
            j.name
        );
    }
}

#[test]
fn press_runs_commands_within_limits_then_stop_homes() {
    let (mut rt, sim) = start(
        sim_board_config().unwrap(),
        &[
            (secs(0.4), ButtonEvent::Task(8)), // key 9 on a 5-task model: ignored, counted
            (secs(0.6), ButtonEvent::Task(5)),
            (secs(1.0), ButtonEvent::Task(0)),
            (secs(6.0), ButtonEvent::Stop),
        ],
    );
    assert_home(&rt, &sim);
    let log = run_until(&mut rt, secs(8.0));
    assert_eq!(rt.stats().counters.unknown_task_presses, 2);
    assert!(
        log.iter()
            .take_while(|e| e.0 < secs(1.0))
            .all(|e| e.1 == TickOutcome::Idle)
    );
    let commanded = count(&log, TickOutcome::Commanded);
    // 4 Hz for 5 s: every running tick commands.
    assert!(
        (18..=21).contains(&commanded),
        "{commanded} commands in 5 s at 4 Hz"
    );
    assert_eq!(count(&log, TickOutcome::Stopped(StopReason::Button)), 1);
    assert_eq!(rt.state(), TaskState::Idle);
    assert_home(&rt, &sim);
    let moves = sim.emulator.lock().unwrap().stats().commands;
    assert!(
        moves as usize >= commanded,
        "the emulator saw {moves} commands"
    );
    rt.stop().unwrap();
}

#[test]
fn camera_stall_holds_then_resumes() {
    let (mut rt, sim) = start(
        sim_board_config().unwrap(),
        &[(secs(0.5), ButtonEvent::Task(1))],
    );
    let before = run_until(&mut rt, secs(3.0));
    assert!(count(&before, TickOutcome::Commanded) >= 8);
    sim.camera.set_stalled(true);
    let stalled = run_until(&mut rt, secs(6.0));
    assert_eq!(
        count(&stalled, TickOutcome::Commanded),
        0,
        "no command without fresh frames"
    );
    assert_eq!(count(&stalled, TickOutcome::Held), stalled.len());
    assert!(matches!(rt.state(), TaskState::Running { task: 1, .. }));
    assert!(rt.stats().counters.stale >= stalled.len() as u64);
    sim.camera.set_stalled(false);
    let after = run_until(&mut rt, secs(8.0));
    assert!(count(&after, TickOutcome::Commanded) >= 6, "{after:?}");
}

#[test]
fn serial_link_drop_reconnects_and_rehomes() {
    let (mut rt, sim) = start(
        sim_board_config().unwrap(),
        &[
            (secs(0.5), ButtonEvent::Task(0)),
            (secs(9.0), ButtonEvent::Task(2)),
        ],
    );
    run_until(&mut rt, secs(3.0));
    sim.link.set_link_down(true);
    let down = run_until(&mut rt, secs(5.0));
    assert_eq!(down[0].1, TickOutcome::LinkDown);
    assert_eq!(count(&down, TickOutcome::Commanded), 0);
    assert_eq!(rt.state(), TaskState::Fault(FaultKind::Link));
    sim.link.set_link_down(false);
    let back = run_until(&mut rt, secs(8.0));
    assert_eq!(rt.state(), TaskState::Idle, "{back:?}");
    assert_home(&rt, &sim);
    assert!(rt.stats().counters.link_faults >= 1);
    // A new press after recovery runs again.
    let again = run_until(&mut rt, secs(11.0));
    assert!(count(&again, TickOutcome::Commanded) >= 5);
    assert!(matches!(rt.state(), TaskState::Running { task: 2, .. }));
}

#[test]
fn task_time_limit_stops_and_homes() {
    let mut board = sim_board_config().unwrap();
    board.control.task_time_limit_s = 3.0;
    let (mut rt, sim) = start(board, &[(secs(1.0), ButtonEvent::Task(4))]);
    let log = run_until(&mut rt, secs(6.0));
    let stop = log
        .iter()
        .find(|e| e.1 == TickOutcome::Stopped(StopReason::TimeLimit))
        .expect("the time limit ends the task");
    assert!(
        stop.0 >= secs(4.0) && stop.0 <= secs(4.3),
        "stopped at {:?}",
        stop.0
    );
    assert_eq!(rt.state(), TaskState::Idle);
    assert_home(&rt, &sim);
}

/// A camera whose `latest` takes 2.4 periods once (the clock is stepped forward), to
/// model one slow tick.
struct SlowOnce {
    inner: Box<dyn Camera>,
    clock: SteppedClock,
    at: Duration,
    by: Duration,
    done: bool,
}

impl Camera for SlowOnce {
    fn name(&self) -> &str {
        "slow-once"
    }
    fn start(&mut self) -> Result<(), CameraError> {
        self.inner.start()
    }
    fn latest(&mut self, out: &mut FrameBuf) -> Result<Option<FrameMeta>, CameraError> {
        let r = self.inner.latest(out);
        if !self.done && self.clock.now() >= self.at {
            self.done = true;
            self.clock.advance(self.by);
        }
        r
    }
    fn max_frame_bytes(&self) -> usize {
        self.inner.max_frame_bytes()
    }
    fn stats(&self) -> CameraStats {
        self.inner.stats()
    }
    fn stop(&mut self) {
        self.inner.stop()
    }
}

#[test]
fn overrun_is_counted_and_the_schedule_does_not_catch_up() {
    let board = sim_board_config().unwrap();
    let (dev, sim) = open_sim(&board, &[(secs(0.2), ButtonEvent::Task(0))], false).unwrap();
    let stepped = sim.stepped.clone().unwrap();
    let Devices {
        camera,
        arm,
        buttons,
        leds,
        clock,
    } = dev;
    let camera = Box::new(SlowOnce {
        inner: camera,
        clock: stepped,
        at: secs(2.0),
        by: secs(0.6),
        done: false,
    });
    let dev = Devices {
        camera,
        arm,
        buttons,
        leds,
        clock,
    };
    let pipe = pipeline(&board);
    let mut rt = Runtime::new(board, pipe, dev).unwrap();
    rt.start().unwrap();
    let t0 = rt.devices().clock.now();
    let log = run_until(&mut rt, t0 + secs(5.0));
    assert_eq!(rt.stats().counters.overruns, 1);
    assert_eq!(
        rt.stats().counters.skipped,
        2,
        "a 0.6 s tick at 4 Hz skips the 2 slots it covered"
    );
    let p = secs(0.25);
    for w in log.windows(2) {
        let gap = w[1].0 - w[0].0;
        assert!(
            gap >= p,
            "ticks {:?} and {:?} are closer than a period: a catch-up burst",
            w[0].0,
            w[1].0
        );
        let k = (w[1].0 - t0).as_secs_f64() / p.as_secs_f64();
        assert!(
            (k - k.round()).abs() < 1e-6,
            "tick at {:?} is off the schedule grid",
            w[1].0
        );
    }
}
