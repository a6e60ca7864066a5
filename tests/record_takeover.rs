//! `armpilot record --sim` with DART pushes (`--perturb`) and the policy's takeovers
//! (`--takeover BUNDLE`): pushed and handed-over steps are flagged, the steps between are
//! the teacher's, the timings and the gripper as asked, and what cannot be drawn or loaded
//! is refused naming the flag before anything is written.

mod common;

use common::{episode_files, record_sim as record};
use std::path::Path;

/// Where the first run of steps flagged PERTURBED (8) starts, and how long it is.
fn first_flagged_run(b: &[(u8, [i64; 6])]) -> (usize, usize) {
    let first = b
        .iter()
        .position(|(f, _)| f & 8 != 0)
        .expect("a flagged step");
    (
        first,
        b[first..].iter().take_while(|(f, _)| f & 8 != 0).count(),
    )
}

/// One trial of T3 on one thread: recorded plainly and disturbed, to compare.
const ONE_TRIAL: [&str; 8] = [
    "--task",
    "3",
    "--episodes",
    "1",
    "--seed",
    "5",
    "--threads",
    "1",
];

/// The first step of `b` flagged PERTURBED (8) and how many are: none in the first second,
/// and until the first, `b` is `a` (the plain recording of the same trial) step for step.
fn flagged_after_a_quiet_second(a: &[(u8, [i64; 6])], b: &[(u8, [i64; 6])]) -> (usize, usize) {
    let first = b
        .iter()
        .position(|(f, _)| f & 8 != 0)
        .expect("a flagged step");
    assert!(
        first >= 30,
        "the teacher's alone for the first second (step {first})"
    );
    assert_eq!(
        a[..first],
        b[..first],
        "the same demonstration before the first flag"
    );
    (first, b.iter().filter(|(f, _)| f & 8 != 0).count())
}

#[test]
fn record_sim_perturbed_pushes_the_arm_in_flagged_bursts_and_the_steps_between_are_the_teachers() {
    // The same trial recorded plainly and with DART pushes: until the first push the two
    // agree step for step; the pushed steps carry flags::PERTURBED (8) and other pulses.
    let tmp = tempfile::tempdir().unwrap();
    let (plain, pushed) = (tmp.path().join("plain"), tmp.path().join("pushed"));
    let common = ONE_TRIAL;
    common::ok(record(&plain, &common).output().unwrap());
    common::ok(
        record(&pushed, &common)
            .args(["--perturb-us", "60"])
            .output()
            .unwrap(),
    );
    let (a, b) = (common::steps(&plain, 0), common::steps(&pushed, 0));
    let (first, n_pushed) = flagged_after_a_quiet_second(&a, &b);
    assert!(
        n_pushed > b.len() / 10 && n_pushed < b.len() * 3 / 5,
        "{n_pushed} of {} steps pushed",
        b.len()
    );
    let moved = (first..first + 12)
        .filter(|&k| k < a.len().min(b.len()) && a[k].1 != b[k].1)
        .count();
    assert!(moved > 0, "a push moves the arm");
    assert!(a.iter().all(|(f, _)| f & 8 == 0), "no flag without pushes");
    let s = common::ok(common::dataset("check", &pushed));
    assert!(s.contains("1 episodes, every step ok"), "{s}");
    let meta = common::first_episode_json(&pushed);
    assert!(meta.contains("sim-scripted-perturbed"), "{meta}");
}

#[test]
fn record_sim_takeover_lets_the_policy_drive_in_flagged_bursts_and_the_teacher_bring_it_back() {
    // The same trial recorded plainly and with the shipped policy taking over: until the
    // first takeover the two agree step for step; the policy's steps carry
    // flags::PERTURBED (8) and its commands, not the demonstrator's; the gripper stays the
    // demonstrator's; the steps between are the demonstrator's and the episode still
    // ends; the same recording twice is byte for byte the same.
    let tmp = tempfile::tempdir().unwrap();
    let (plain, taken, again) = (
        tmp.path().join("plain"),
        tmp.path().join("taken"),
        tmp.path().join("again"),
    );
    let common = ONE_TRIAL;
    let bundle = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default");
    common::ok(record(&plain, &common).output().unwrap());
    for d in [&taken, &again] {
        common::ok(
            record(d, &common)
                .args(["--takeover", bundle.to_str().unwrap()])
                .output()
                .unwrap(),
        );
    }
    let (a, b) = (common::steps(&plain, 0), common::steps(&taken, 0));
    let (first, n_taken) = flagged_after_a_quiet_second(&a, &b);
    assert!(
        n_taken > b.len() / 5 && n_taken < b.len() * 4 / 5,
        "{n_taken} of {} steps the policy's",
        b.len()
    );
    assert!(
        b.len() - n_taken > b.len() / 5,
        "the teacher drives between the takeovers"
    );
    let end = b[first..]
        .iter()
        .position(|(f, _)| f & 8 == 0)
        .map_or(b.len(), |k| first + k);
    let differ = (first..end.min(a.len()))
        .filter(|&k| a[k].1[..5] != b[k].1[..5])
        .count();
    assert!(
        differ > (end - first) / 2,
        "the policy moves the arm its own way ({differ} of {} steps)",
        end - first
    );
    assert_eq!(
        episode_files(&taken),
        episode_files(&again),
        "drawn from the seed"
    );
    let s = common::ok(common::dataset("check", &taken));
    assert!(s.contains("1 episodes, every step ok"), "{s}");
    let meta = common::first_episode_json(&taken);
    assert!(meta.contains("sim-scripted-takeover"), "{meta}");
}

#[test]
fn record_sim_takeover_gap_and_burst_set_when_and_how_long_the_policy_drives() {
    // Fixed ranges: the first burst starts 1.5 s in (step 45 at 30 Hz) and lasts 4 s (120
    // steps), against the default's 0.5-1.5 s (at most 45 steps).
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("long");
    let bundle = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default");
    common::ok(
        record(&d, &ONE_TRIAL)
            .args(["--takeover", bundle.to_str().unwrap()])
            .args(["--takeover-gap", "1.5,1.5", "--takeover-burst", "4,4"])
            .output()
            .unwrap(),
    );
    let b = common::steps(&d, 0);
    let (first, run) = first_flagged_run(&b);
    assert!(
        (44..=46).contains(&first),
        "the first burst at step {first}"
    );
    assert!((118..=122).contains(&run), "a 4 s burst: {run} steps");
    let gap = b[first + run..]
        .iter()
        .take_while(|(f, _)| f & 8 == 0)
        .count();
    assert!(
        first + run + gap == b.len() || (44..=46).contains(&gap),
        "then 1.5 s of the demonstrator: {gap} steps"
    );
}

/// One trial of task `task` with the shipped policy taking over as `how` says and handing
/// over once: it succeeds, the policy drives from the start, the demonstrator from the
/// handover to the end, from where the policy left the arm. The steps and the handover's
/// `(first, run)` of flagged steps.
fn handed_over_once(task: &str, how: &[&str]) -> (Vec<(u8, [i64; 6])>, usize, usize) {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("once");
    let bundle = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default");
    let mut trial = ONE_TRIAL;
    trial[1] = task;
    let out = common::ok(
        record(&d, &trial)
            .args(["--takeover", bundle.to_str().unwrap()])
            .args(how)
            .output()
            .unwrap(),
    );
    assert!(out.contains("(1 marked success)"), "{out}");
    let b = common::steps(&d, 0);
    let (first, run) = first_flagged_run(&b);
    assert!(first <= 8, "the policy from the start: step {first}");
    assert!(first + run < b.len(), "handed over before the end");
    assert!(
        b[first + run..].iter().all(|(f, _)| f & 8 == 0),
        "the demonstrator to the end"
    );
    let h = first + run;
    assert_eq!(b[h].1[..5], b[h - 1].1[..5], "held at the handover");
    (b, first, run)
}

#[test]
fn record_sim_takeover_until_close_hands_over_before_the_policys_first_grasp() {
    // T1: the shipped policy drives from the start, the gripper too (flagged), opens the
    // fingers and comes down to grasp; the demonstrator takes the arm before that close
    // reaches it and finishes the task. The gripper's pulses: open past 1500 (16 mm of
    // the 32 between 600 and 2400 us), a grasp below 1275 (12 mm).
    let (b, first, run) = handed_over_once("1", &["--takeover-until-close"]);
    let gripper: Vec<i64> = b[first..first + run].iter().map(|(_, p)| p[5]).collect();
    let opened = gripper
        .iter()
        .position(|g| *g > 1500)
        .expect("the policy opened");
    assert!(
        gripper[opened..].iter().all(|g| *g >= 1275),
        "no close of the policy's reached the arm: {gripper:?}"
    );
    // The demonstrator takes the arm where the policy left it: the handover step holds
    // the pose (above), and the next second moves less than the safety stage's 120 us a
    // step (the cap a jump back onto the demonstrator's own path would hit).
    let h = first + run;
    let most = (h..h + 30)
        .map(|k| {
            (0..5)
                .map(|j| (b[k + 1].1[j] - b[k].1[j]).abs())
                .max()
                .unwrap()
        })
        .max()
        .unwrap();
    assert!(most < 100, "a step of {most} us after the handover");
}

#[test]
fn record_sim_takeover_until_stuck_hands_over_once_the_trial_stops_getting_anywhere() {
    // T2, 2 s: the shipped policy drives from the start (flagged) and reaches no
    // milestone in its first two seconds (the plate is 10-20 cm away), so the
    // demonstrator takes the arm at 2 s (the 60th step at 30 Hz), from where it is, and
    // pushes the plate in; no burst after that.
    let (_, first, run) = handed_over_once("2", &["--takeover-until-stuck", "2"]);
    assert!(
        (59..=61).contains(&(first + run)),
        "handed over at 2 s: step {}",
        first + run
    );
}

#[test]
fn record_sim_takeover_gripper_gives_the_policy_the_gripper_too() {
    // T4, where the squeeze is the skill: by default the policy's bursts leave the gripper
    // to the demonstrator (the same commands as a plain recording in the first burst);
    // with --takeover-gripper the policy's gripper commands are recorded in them.
    let tmp = tempfile::tempdir().unwrap();
    let bundle = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default");
    // (Seed 3: a trial whose first burst finds the shipped policy's gripper away from the
    // demonstrator's — in many it is at the same limit, open or shut.)
    let mut trial = ONE_TRIAL;
    trial[1] = "4";
    trial[5] = "3";
    let run = |name: &str, extra: &[&str]| {
        let d = tmp.path().join(name);
        common::ok(record(&d, &trial).args(extra).output().unwrap());
        common::steps(&d, 0)
    };
    let tk = ["--takeover", bundle.to_str().unwrap()];
    let plain = run("plain", &[]);
    let taken = run("taken", &tk);
    let gripped = run("gripped", &[&tk[..], &["--takeover-gripper"]].concat());
    let (first, _) = flagged_after_a_quiet_second(&plain, &taken);
    let end = taken[first..]
        .iter()
        .position(|(f, _)| f & 8 == 0)
        .map_or(taken.len(), |k| first + k);
    let gripper_differs = |x: &[(u8, [i64; 6])]| {
        (first..end.min(x.len()).min(plain.len()))
            .filter(|&k| plain[k].1[5] != x[k].1[5])
            .count()
    };
    assert_eq!(
        gripper_differs(&taken),
        0,
        "the gripper stays the demonstrator's"
    );
    assert!(gripped[first].0 & 8 != 0, "the same bursts");
    assert!(
        gripper_differs(&gripped) > 0,
        "--takeover-gripper: the policy's gripper in the first burst"
    );
}

#[test]
fn record_refuses_a_takeover_bundle_it_cannot_load_and_a_takeover_off_the_simulator() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("d");
    let none = tmp.path().join("no-bundle");
    let o = record(&d, &["--takeover", none.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("--takeover") && e.contains("no-bundle"),
        "names the flag and the bundle: {e}"
    );
    assert!(!e.contains("panicked"), "{e}");
    assert!(!d.exists(), "nothing written");
    let o = common::armpilot()
        .args(["record", "--out", d.to_str().unwrap(), "--takeover"])
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("need --sim"), "{e}");
    assert!(!d.exists(), "nothing written");
    let o = record(&d, &["--takeover-gripper"]).output().unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("--takeover-gripper") && e.contains("--takeover BUNDLE"),
        "{e}"
    );
    assert!(!d.exists(), "nothing written");
}

#[test]
fn record_refuses_takeover_timings_it_cannot_draw_from_naming_the_flag() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("d");
    let bundle = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default");
    let tk = ["--takeover", bundle.to_str().unwrap()];
    for (args, says) in [
        (
            &["--takeover-burst", "2,5"][..],
            "--takeover-burst: name the bundle",
        ),
        (
            &["--takeover-gap", "1,2"][..],
            "--takeover-gap: name the bundle",
        ),
        (
            &["--takeover-until-close"][..],
            "--takeover-until-close: name the bundle",
        ),
        (
            &[
                tk[0],
                tk[1],
                "--takeover-until-close",
                "--takeover-burst",
                "2,5",
            ][..],
            "--takeover-burst with --takeover-until-close: the policy drives from the start",
        ),
        (
            &["--takeover-until-stuck", "5"][..],
            "--takeover-until-stuck: name the bundle",
        ),
        (
            &[
                tk[0],
                tk[1],
                "--takeover-until-stuck",
                "5",
                "--takeover-gripper",
            ][..],
            "--takeover-gripper with --takeover-until-stuck: the policy drives from the start",
        ),
        (
            &[
                tk[0],
                tk[1],
                "--takeover-until-stuck",
                "5",
                "--takeover-until-close",
            ][..],
            "--takeover-until-close with --takeover-until-stuck: choose one",
        ),
        (
            &[tk[0], tk[1], "--takeover-until-stuck", "0.1"][..],
            "--takeover-until-stuck: until stuck for 0.1 s: expected 0.5 to 120 s",
        ),
        (
            &[tk[0], tk[1], "--takeover-until-stuck", "NaN"][..],
            "--takeover-until-stuck: until stuck for NaN s: expected",
        ),
        (
            &[tk[0], tk[1], "--takeover-burst", "5,2"][..],
            "--takeover-burst 5,2 s: expected MIN,MAX",
        ),
        (
            &[tk[0], tk[1], "--takeover-burst", "0,2"][..],
            "--takeover-burst 0,2 s: expected",
        ),
        (
            &[tk[0], tk[1], "--takeover-gap", "-1,2"][..],
            "--takeover-gap -1,2 s: expected",
        ),
        (
            &[tk[0], tk[1], "--takeover-gap", "2"][..],
            "expected MIN,MAX in seconds",
        ),
        (
            &[tk[0], tk[1], "--takeover-gap", "a,b"][..],
            "expected MIN,MAX in seconds",
        ),
    ] {
        let o = record(&d, args).output().unwrap();
        assert!(!o.status.success(), "{args:?}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(says), "{args:?}: {e}");
        assert!(!e.contains("panicked"), "{e}");
        assert!(!d.exists(), "nothing written");
    }
}
