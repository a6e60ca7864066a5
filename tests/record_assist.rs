//! `armpilot record --assist`: the shipped policy drives a teleoperated recording on the
//! simulated board until the (scripted) operator moves, then hands back when they let go.

mod common;

use armpilot::board::BoardConfig;
use armpilot::dataset::{self, Dataset, flags};
use armpilot::record::assist::{Assist, AssistError, Driver, HAND_BACK_AFTER};
use armpilot::record::robot::{Event, Recorder};
use armpilot::runtime::simboard::{open_sim, sim_board_config};
use armpilot::teleop::Action;
use armpilot::teleop::scripted::{Scripted, ScriptedInput};
use std::path::{Path, PathBuf};
use std::time::Duration;

fn default_bundle() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default")
}

fn tasks() -> Vec<String> {
    armpilot::record::PAPER_TASKS
        .iter()
        .map(|s| s.to_string())
        .collect()
}

fn recorder(dir: &Path, board: BoardConfig, input: Vec<(f32, Scripted)>) -> Recorder {
    let (dev, _sim) = open_sim(&board, &[], false).unwrap();
    let meta = armpilot::record::dataset_meta(
        &board,
        &armpilot::record::PAPER_TASKS,
        30.0,
        "00".repeat(32),
    );
    let ds = Dataset::create_or_append(dir, meta).unwrap();
    let input = ScriptedInput::at_seconds(input);
    let assist = Assist::new(&board, &default_bundle(), &tasks()).unwrap();
    Recorder::new(board, dev, Box::new(input), ds, 0)
        .unwrap()
        .with_assist(assist)
}

/// Ticks at 30 Hz for `seconds`; at each tick its time, who drove, what happened and the
/// pulses commanded.
fn run(r: &mut Recorder, seconds: f32) -> Vec<(f32, Option<Driver>, Event, Vec<u16>)> {
    let clock = r.devices().clock.clone();
    let t0 = clock.now();
    let until = t0 + Duration::from_secs_f32(seconds);
    let mut out = vec![];
    while clock.now() < until {
        let e = r.tick().unwrap();
        let pulses = r.devices().arm.last_commanded().to_vec();
        out.push(((clock.now() - t0).as_secs_f32(), r.driver(), e, pulses));
        clock.sleep_until(clock.now() + Duration::from_micros(33_333));
    }
    out
}

#[test]
fn the_policy_drives_until_the_operator_moves_and_drives_again_after_they_let_go() {
    let tmp = tempfile::tempdir().unwrap();
    let board = sim_board_config().unwrap();
    let n = board.arm.joints.len();
    // Start at 0.2 s; the operator touches the stick at 3.0 s (barely moving), moves the
    // tip back and up from 3.5 to 4.0 s, then lets go.
    let mut r = recorder(
        tmp.path(),
        board,
        vec![
            (0.2, Scripted::Act(Action::StartStop)),
            (3.0, Scripted::Move([0.01, 0.0, 0.0, 0.0, 0.0], 0.0)),
            (3.5, Scripted::Move([-1.0, 0.0, 1.0, 0.0, 0.0], 0.0)),
            (4.0, Scripted::Move([0.0; 5], 0.0)),
            (7.0, Scripted::Act(Action::StartStop)),
        ],
    );
    let home = r.devices().arm.last_commanded().to_vec();
    let ticks = run(&mut r, 7.5);
    let who = |from: f32, to: f32| -> Vec<Option<Driver>> {
        ticks
            .iter()
            .filter(|(t, ..)| (from..to).contains(t))
            .map(|(_, d, ..)| *d)
            .collect()
    };
    assert!(
        who(0.0, 0.15).iter().all(Option::is_none),
        "idle: no driver"
    );
    assert!(who(0.5, 2.95).iter().all(|d| *d == Some(Driver::Policy)));
    assert!(
        who(3.05, 4.0 + HAND_BACK_AFTER.as_secs_f32() - 0.05)
            .iter()
            .all(|d| *d == Some(Driver::Operator))
    );
    assert!(who(5.1, 6.9).iter().all(|d| *d == Some(Driver::Policy)));
    // The episode ends at 7.0 s with the policy driving: the arm stays where it left it
    // (the teleoperation takes it from there, not from where the operator let go).
    let end = ticks
        .iter()
        .position(|t| matches!(t.2, Event::Kept(0, _)))
        .unwrap();
    for t in &ticks[end..] {
        let d =
            t.3.iter()
                .zip(&ticks[end - 1].3)
                .map(|(a, b)| a.abs_diff(*b))
                .max();
        assert!(
            d.unwrap() <= 25,
            "{:.2} s: {:?} after {:?}",
            t.0,
            t.3,
            ticks[end - 1].3
        );
    }
    assert_eq!(ticks[end].1, None);
    r.stop().unwrap();

    let ds = r.dataset();
    assert_eq!(dataset::check(ds.dir()).unwrap(), 1);
    let e = dataset::read_episode(ds.meta(), &ds.episode_dir(0)).unwrap();
    assert_eq!(e.meta.source, "teleop-assist");
    // Step times count from the episode's start (0.2 s into the run).
    let at = |s: &dataset::StepRow| s.t_s as f32 + 0.2;
    let flagged = |s: &dataset::StepRow| s.flags & flags::PERTURBED != 0;
    // The policy's steps are flagged (from its first command on), the operator's are not.
    let policy: Vec<_> = e
        .steps
        .iter()
        .filter(|s| (0.5..2.95).contains(&at(s)))
        .collect();
    let operator: Vec<_> = e
        .steps
        .iter()
        .filter(|s| (3.02..4.95).contains(&at(s)))
        .collect();
    let again: Vec<_> = e
        .steps
        .iter()
        .filter(|s| (5.05..6.9).contains(&at(s)))
        .collect();
    assert!(policy.len() > 50 && operator.len() > 40 && again.len() > 40);
    assert!(policy.iter().all(|s| flagged(s)), "policy steps unflagged");
    assert!(
        operator.iter().all(|s| !flagged(s)),
        "operator steps flagged"
    );
    assert!(again.iter().all(|s| flagged(s)), "handed back: unflagged");
    // The policy moved the arm away from home before the operator took it ...
    let seam = e
        .steps
        .windows(2)
        .find(|w| flagged(&w[0]) && !flagged(&w[1]))
        .unwrap();
    let last_policy = seam[0].pulses.clone();
    let moved = |a: &[u16], b: &[u16]| a.iter().zip(b).map(|(x, y)| x.abs_diff(*y)).max();
    assert!(moved(&last_policy, &home).unwrap() > 100, "{last_policy:?}");
    // ... and the operator took it from there (a touch leaves it where it was), not from
    // where the teleoperation last was (home: the arm would head back there).
    for s in e.steps.iter().filter(|s| (3.02..3.5).contains(&at(s))) {
        let d = moved(&s.pulses[..n], &last_policy[..n]).unwrap();
        assert!(
            d <= 25,
            "{:.2} s: {:?} from {last_policy:?}",
            at(s),
            s.pulses
        );
    }
    // The operator's motion moved the arm.
    let end_operator = &operator.last().unwrap().pulses;
    assert!(moved(end_operator, &last_policy).unwrap() > 50);
}

#[test]
fn a_bundle_of_other_tasks_or_none_is_refused_by_name() {
    let board = sim_board_config().unwrap();
    let mut other = tasks();
    other.swap(0, 1);
    let e = Assist::new(&board, &default_bundle(), &other).unwrap_err();
    assert!(matches!(e, AssistError::Tasks { .. }));
    let msg = e.to_string();
    assert!(
        msg.contains("--assist") && msg.contains("push_plate") && msg.contains("--tasks"),
        "{msg}"
    );
    let tmp = tempfile::tempdir().unwrap();
    let e = Assist::new(&board, tmp.path(), &tasks()).unwrap_err();
    let msg = e.to_string();
    assert!(
        matches!(e, AssistError::Prepare { .. }) && msg.contains(&tmp.path().display().to_string()),
        "{msg}"
    );
}

#[test]
fn the_command_refuses_assist_in_the_simulator_and_a_bundle_it_cannot_load() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    let run = |args: &[&str]| {
        let o = common::armpilot()
            .args(["record", "--out", out.to_str().unwrap()])
            .args(args)
            .output()
            .unwrap();
        assert!(!o.status.success());
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let err = run(&["--sim", "--assist", "models/default"]);
    assert!(
        err.contains("--assist") && err.contains("--takeover"),
        "{err}"
    );
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("board/sim.toml");
    let missing = tmp.path().join("no-such-bundle");
    let err = run(&[
        "--config",
        config.to_str().unwrap(),
        "--keyboard",
        "--assist",
        missing.to_str().unwrap(),
    ]);
    assert!(
        err.contains(&format!("--assist {}", missing.display())),
        "{err}"
    );
    // Refused before anything was written.
    assert!(!out.join("dataset.json").exists());
}
