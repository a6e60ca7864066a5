//! How the simulator's demonstrator grasps. `armpilot record --sim --miss-grasp MM`: the
//! first grasp comes down beside the object, closes on nothing (flagged), and the
//! demonstrator grasps again from there, low (the lesson). `--low-approach MM`: T1's grasp
//! comes down beside the wrap and in over it low. Tasks they do not change are unchanged;
//! bad values are refused naming the flag.

mod common;

use armpilot::runtime::simboard::sim_board_config;
use armpilot::servo::kinematics::{ArmModel, forward};
use common::ok;
use std::path::Path;
use std::process::Output;

fn record(out: &Path, task: &str, extra: &[&str]) -> Output {
    common::armpilot()
        .args(["record", "--sim", "--task", task, "--episodes", "1"])
        .args(["--seed", "5", "--threads", "1", "--out"])
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

/// Episode 0's `(flags, pulses)` rows ([`common::steps`]).
fn rows(dir: &Path) -> Vec<(u8, [i64; 6])> {
    common::steps(dir, 0)
}

/// The gripper's pulse on board/sim.toml: 600 shut, 2288 at the demonstrator's 30 mm.
const SHUT: i64 = 600;
const OPEN: i64 = 2288;

/// The arm's pose (base, shoulder, elbow) at the first tick at or after `from` where the
/// gripper is shut again after having been open.
fn first_close_after(r: &[(u8, [i64; 6])], from: usize) -> Option<(usize, [i64; 3])> {
    let opened = from + r[from..].iter().position(|(_, p)| p[5] == OPEN)?;
    let shut = opened + r[opened..].iter().position(|(_, p)| p[5] == SHUT)?;
    let p = r[shut].1;
    Some((shut, [p[0], p[1], p[2]]))
}

fn off(a: [i64; 3], b: [i64; 3]) -> i64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum()
}

#[test]
fn record_sim_miss_grasp_closes_beside_the_wrap_flagged_then_grasps_it_again() {
    let tmp = tempfile::tempdir().unwrap();
    let (plain, missed) = (tmp.path().join("plain"), tmp.path().join("missed"));
    ok(record(&plain, "1", &[]));
    let s = ok(record(&missed, "1", &["--miss-grasp", "10"]));
    assert!(
        s.contains("(1 marked success)"),
        "the retry takes the wrap: {s}"
    );
    let (a, b) = (rows(&plain), rows(&missed));
    assert!(a.iter().all(|(f, _)| f & 8 == 0), "no flag without a miss");
    // One run of flagged steps, after the same start as the plain demonstration.
    let first = b.iter().position(|(f, _)| f & 8 != 0).expect("flagged");
    let len = b[first..].iter().take_while(|(f, _)| f & 8 != 0).count();
    assert!(first >= 20, "the start is the teacher's (step {first})");
    assert_eq!(
        a[..first],
        b[..first],
        "the same demonstration until the miss"
    );
    assert!(
        b[first + len..].iter().all(|(f, _)| f & 8 == 0),
        "one miss, then the teacher's"
    );
    assert!(
        len >= 60,
        "approach, descent and close: {len} steps (≥ 2 s)"
    );
    // The miss closes inside the flagged run, away from where the plain grasp closes.
    let (_, good) = first_close_after(&a, 0).expect("the plain demonstration grasps");
    let (at, miss) = first_close_after(&b, 0).expect("the miss closes");
    assert!(
        at >= first && at < first + len,
        "the empty close is flagged (step {at}, flagged {first}..{})",
        first + len
    );
    assert!(
        off(miss, good) > 40,
        "the miss is beside the wrap: {miss:?} against {good:?}"
    );
    // After it the fingers open again and close where the plain grasp did (the wrap
    // may have been nudged by the miss: nearer than the miss, not to the microsecond).
    let (again, retry) = first_close_after(&b, first + len).expect("a second grasp");
    assert!(
        off(retry, good) < off(miss, good) / 2,
        "the retry at step {again} grasps the wrap: {retry:?}, the plain {good:?}, the miss {miss:?}"
    );
    // low, from beside it: no climb to the travel height and back (that took 6 s here)
    assert!(
        again - at < 150,
        "the retry closes {} s after the miss",
        (again - at) as f32 / 30.0
    );
    assert!(b.len() > a.len() + 60, "the miss costs time");
    let meta = common::first_episode_json(&missed);
    assert!(meta.contains("sim-scripted-missed"), "{meta}");
}

#[test]
fn record_sim_miss_grasp_misses_the_towel_too_and_takes_it_on_the_second_try() {
    // T5's towel is 110 x 80 mm: the miss is measured from its edge, not its centre (a
    // miss 10 mm from the centre would land on it and take it).
    let tmp = tempfile::tempdir().unwrap();
    let missed = tmp.path().join("missed");
    let s = ok(record(&missed, "5", &["--miss-grasp", "10"]));
    assert!(s.contains("(1 marked success)"), "{s}");
    let b = rows(&missed);
    let first = b.iter().position(|(f, _)| f & 8 != 0).expect("flagged");
    let len = b[first..].iter().take_while(|(f, _)| f & 8 != 0).count();
    let (at, _) = first_close_after(&b, 0).expect("the miss closes");
    assert!(
        at >= first && at < first + len,
        "the empty close is flagged"
    );
    let (again, _) = first_close_after(&b, first + len)
        .expect("a second grasp: the first did not take the towel");
    assert!(again - at < 150, "low, from beside it");
    let meta = common::first_episode_json(&missed);
    assert!(meta.contains("sim-scripted-missed"), "{meta}");
}

#[test]
fn record_sim_miss_grasp_leaves_a_task_without_a_grasp_as_it_was() {
    // T4 squeezes the pliers' handles: no grasp to miss, the recording unchanged.
    unchanged_by("4", &["--miss-grasp", "30"]);
}

/// Task `task`'s trial recorded with `flag` is the plain one, step for step, and its
/// source says nothing of the flag.
fn unchanged_by(task: &str, flag: &[&str]) {
    let tmp = tempfile::tempdir().unwrap();
    let (plain, with) = (tmp.path().join("plain"), tmp.path().join("with"));
    ok(record(&plain, task, &[]));
    ok(record(&with, task, flag));
    let (a, b) = (rows(&plain), rows(&with));
    assert!(!a.is_empty());
    assert_eq!(a, b, "{flag:?} changed T{task}");
    let meta = common::first_episode_json(&with);
    assert!(
        meta.contains("\"sim-scripted\""),
        "{flag:?}: nothing of it in the source: {meta}"
    );
}

/// `flag=bad` for each of `bads` is refused naming the flag and `range`, before anything
/// is written; the flag without `--sim` (given `ok_value`) is refused as needing it (that
/// error returned).
fn refused(flag: &str, bads: &[&str], range: &str, ok_value: &str) -> String {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("d");
    for bad in bads {
        let o = record(&d, "1", &[&format!("{flag}={bad}")]);
        assert!(!o.status.success(), "{bad} accepted");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(flag) && e.contains(range), "{bad}: {e}");
        assert!(!e.contains("panicked"), "{e}");
        assert!(!d.exists(), "nothing written for {bad}");
    }
    let o = common::armpilot()
        .args(["record", "--out", d.to_str().unwrap(), flag, ok_value])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains(flag) && e.contains("need --sim"), "{e}");
    assert!(!d.exists(), "nothing written");
    e.into_owned()
}

#[test]
fn record_refuses_a_miss_it_cannot_make_naming_the_flag() {
    refused("--miss-grasp", &["60", "nan", "-5"], "0..=50 mm", "30");
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("d");
    let bundle = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default");
    let o = common::armpilot()
        .args([
            "record",
            "--sim",
            "--out",
            d.to_str().unwrap(),
            "--miss-grasp",
            "10",
        ])
        .arg("--takeover")
        .arg(&bundle)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("--miss-grasp with --takeover") && e.contains("two datasets"),
        "{e}"
    );
    assert!(!d.exists(), "nothing written");
}

/// The fingertips' point (mm, table frame) at `pulses` (base … gripper) on board/sim.toml.
fn tip(m: &ArmModel, pulses: [i64; 6]) -> [f32; 3] {
    let at = |ch: u8| {
        (0..6)
            .find(|&k| m.channel(k) == Some(ch))
            .map(|k| pulses[k] as f32)
    };
    forward(&m.angles(at)).tip
}

/// Steps before the first close with the tip low (below 40 mm) yet more than 40 mm
/// across the table from where that close happens: coming in beside the object.
fn low_and_beside(r: &[(u8, [i64; 6])]) -> (usize, [f32; 3]) {
    let m = ArmModel::new(&sim_board_config().unwrap().arm);
    let (at, _) = first_close_after(r, 0).expect("a grasp");
    let c = tip(&m, r[at].1);
    let n = r[..at]
        .iter()
        .map(|(_, p)| tip(&m, *p))
        .filter(|t| t[2] < 40.0 && (t[0] - c[0]).hypot(t[1] - c[1]) > 40.0)
        .count();
    (n, c)
}

#[test]
fn record_sim_low_approach_comes_down_beside_the_wrap_and_in_over_it_low() {
    let tmp = tempfile::tempdir().unwrap();
    let (plain, low) = (tmp.path().join("plain"), tmp.path().join("low"));
    ok(record(&plain, "1", &[]));
    let s = ok(record(&low, "1", &["--low-approach", "25"]));
    assert!(
        s.contains("(1 marked success)"),
        "the low grasp takes the wrap: {s}"
    );
    let (a, b) = (rows(&plain), rows(&low));
    let ((n_plain, c_plain), (n_low, c_low)) = (low_and_beside(&a), low_and_beside(&b));
    assert_eq!(
        n_plain, 0,
        "straight down over the wrap from the travel height"
    );
    assert!(
        n_low >= 15,
        "in low from beside the wrap: {n_low} steps (0.5 s or more)"
    );
    assert!(
        (c_low[0] - c_plain[0]).hypot(c_low[1] - c_plain[1]) < 10.0
            && (c_low[2] - c_plain[2]).abs() < 5.0,
        "both close on the wrap: {c_low:?} against {c_plain:?}"
    );
    assert!(
        b.iter().all(|(f, _)| f & 8 == 0),
        "nothing flagged: all of it is the lesson"
    );
    let meta = common::first_episode_json(&low);
    assert!(meta.contains("\"sim-scripted-low\""), "{meta}");
}

#[test]
fn record_sim_low_approach_leaves_the_towel_grasp_as_it_was() {
    // T5's block stands 28 mm tall beside the towel: its grasp keeps the travel height.
    unchanged_by("5", &["--low-approach", "25"]);
}

#[test]
fn record_refuses_a_low_approach_it_cannot_fly_naming_the_flag() {
    let e = refused(
        "--low-approach",
        &["10", "90", "nan", "-5"],
        "20..=80 mm",
        "25",
    );
    assert!(e.contains("--low-approach need --sim"), "{e}");
}

#[test]
fn record_sim_low_approach_handed_back_low_beside_the_wrap_comes_in_from_there() {
    // The shipped policy drives T1 until its first close (flagged) and hands the arm back
    // low near the wrap: the low demonstrator comes in from there at 25 mm; the plain one
    // goes back up to the travel height (85 mm) and down again.
    let tmp = tempfile::tempdir().unwrap();
    let bundle = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default");
    let m = ArmModel::new(&sim_board_config().unwrap().arm);
    let mut top = Vec::new();
    for (name, low) in [("plain", &[][..]), ("low", &["--low-approach", "25"][..])] {
        let d = tmp.path().join(name);
        let mut args = vec![
            "--takeover",
            bundle.to_str().unwrap(),
            "--takeover-until-close",
        ];
        args.extend(low);
        let s = ok(record(&d, "1", &args));
        assert!(s.contains("(1 marked success)"), "{name}: {s}");
        let b = rows(&d);
        let h = 1 + b
            .iter()
            .rposition(|(f, _)| f & 8 != 0)
            .expect("the policy drove");
        let handed = tip(&m, b[h].1);
        assert!(handed[2] < 60.0, "{name}: handed back low: {handed:?}");
        let (at, _) = first_close_after(&b, h).expect("the demonstrator grasps");
        let highest = b[h..at]
            .iter()
            .map(|(_, p)| tip(&m, *p)[2])
            .fold(f32::MIN, f32::max);
        top.push(highest);
        let meta = common::first_episode_json(&d);
        let source = if low.is_empty() {
            "\"sim-scripted-takeover\""
        } else {
            "\"sim-scripted-low-takeover\""
        };
        assert!(meta.contains(source), "{meta}");
    }
    assert!(
        top[0] > 80.0,
        "the plain demonstrator climbs: {} mm",
        top[0]
    );
    assert!(
        top[1] < 40.0,
        "the low one comes in from there: {} mm",
        top[1]
    );
}

/// `episode.json`'s `objects`, as (kind, place in mm).
fn places(dir: &Path) -> Vec<(String, [f32; 2])> {
    let v: serde_json::Value = serde_json::from_str(&common::first_episode_json(dir)).unwrap();
    let objects = v["objects"]
        .as_array()
        .expect("objects in a simulated episode");
    objects
        .iter()
        .map(|o| {
            let at = |k: usize| o["at_mm"][k].as_f64().expect("at_mm: two numbers") as f32;
            (o["kind"].as_str().unwrap().to_string(), [at(0), at(1)])
        })
        .collect()
}

#[test]
fn record_sim_says_where_the_objects_stood_where_the_demonstrator_then_grasps_and_pushes() {
    // T1: the wrap and the plate; the demonstrator's first close is on the wrap's place.
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("t1");
    ok(record(&d, "1", &[]));
    let p = places(&d);
    let kinds: Vec<&str> = p.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(kinds, ["wrap", "plate"]);
    let m = ArmModel::new(&sim_board_config().unwrap().arm);
    let r = rows(&d);
    let (shut, _) = first_close_after(&r, 0).expect("a grasp");
    let t = tip(&m, r[shut].1);
    let from = |at: [f32; 2]| (t[0] - at[0]).hypot(t[1] - at[1]);
    assert!(
        from(p[0].1) < 15.0,
        "closed {:.0} mm from the wrap's recorded place",
        from(p[0].1)
    );
    assert!(from(p[1].1) > 100.0, "not at the plate's");
    // T2: the plate, then the circle of tape it is pushed into; the episode ends with the
    // plate there (the judge's success), so the last pose is near the tape, not the start.
    let d = tmp.path().join("t2");
    ok(record(&d, "2", &[]));
    let p = places(&d);
    let kinds: Vec<&str> = p.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(kinds, ["plate", "tape-circle"]);
    assert!(
        common::first_episode_json(&d).contains("\"success\""),
        "the push succeeded"
    );
    let (plate, tape) = (p[0].1, p[1].1);
    assert!(
        (plate[0] - tape[0]).hypot(plate[1] - tape[1]) > 30.0,
        "apart at the start"
    );
}

#[test]
fn an_episode_json_without_objects_still_checks() {
    // Datasets recorded before the field, and the robot's (where nothing measures it, the
    // field is left out: src/record/robot/tests.rs), read and check.
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("d");
    ok(record(&d, "3", &[]));
    let path = d.join("episodes/000000/episode.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v.as_object_mut().unwrap().remove("objects");
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    let s = ok(common::dataset("check", &d));
    assert!(s.contains("every step ok"), "{s}");
}
