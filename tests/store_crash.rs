//! Crash consistency: run the real `armpilot install` (and `rollback`) into a temporary
//! store and SIGKILL it after random delays, many times. After every kill `current` (and
//! `previous`) must resolve to a complete bundle whose files all match their sha256, and
//! a later install must still succeed and clear the leftovers. Half the runs go at full
//! speed and are killed after a random delay; the other half pause at each step (the
//! `ARMPILOT_STORE_PAUSE_MS` test hook) and are killed in the pause after a random step,
//! so kills also land in the millisecond-wide windows between the activation steps.
//!
//! Reproduce a run with `STORE_CRASH_SEED=<seed printed by the test>`.

mod common;
mod store_util;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use store_util::*;

const ITERATIONS: usize = 30;
/// Every other run pauses this long at each step (`ARMPILOT_STORE_PAUSE_MS`).
const PAUSE_MS: u64 = 60;

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        // xorshift64*
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
}

fn armpilot(root: &Path, args: &[&str], src: Option<&Path>) -> Command {
    let mut c = common::armpilot();
    c.args(args)
        .arg("--config")
        .arg(repo().join("board/sim.toml"))
        .arg("--store")
        .arg(root);
    if let Some(s) = src {
        c.arg(s);
    }
    c.stdout(Stdio::null()).stderr(Stdio::null());
    c
}

/// Every link that exists must resolve to a complete bundle. Returns current's version.
fn check_links(root: &Path, must_exist: bool) -> Option<String> {
    let prev = link(root, "previous");
    if let Some(p) = prev {
        assert_complete(&root.join(p));
    }
    match link(root, "current") {
        Some(c) => {
            let dir = root.join(&c);
            assert!(dir.is_dir(), "current -> {} does not resolve", c.display());
            Some(assert_complete(&dir))
        }
        None => {
            assert!(!must_exist, "current vanished");
            None
        }
    }
}

/// Where a killed install had got to, judged from the store afterwards (an index into
/// `STAGES`).
fn stage_reached(root: &Path, version: &str) -> usize {
    let prefix = format!("armpilot-default-{version}-");
    let in_versions = version_names(root).iter().any(|n| n.starts_with(&prefix));
    let current = link(root, "current").map(|c| assert_complete(&root.join(c)));
    let previous = link(root, "previous").map(|p| assert_complete(&root.join(p)));
    match (in_versions, current.as_deref() == Some(version)) {
        (false, _) => 0,
        (true, false) if previous.is_some() && previous == current => 2,
        (true, false) => 1,
        (true, true) => 3,
    }
}

const STAGES: [&str; 4] = [
    "not yet in versions/",
    "in versions/",
    "previous swapped",
    "current swapped",
];
/// The pause points of an install, and the stage a kill during each pause must find.
const STEPS: [(&str, usize); 5] = [
    ("received", 0),
    ("validated", 0),
    ("in versions/", 1),
    ("previous swapped", 2),
    ("current swapped", 3),
];

/// Run `cmd` (with pauses) and SIGKILL it during the pause after `step`. Returns false if
/// the command finished without reaching that step.
fn kill_at_step(mut cmd: Command, step: &str, rng: &mut Rng) -> bool {
    cmd.env("ARMPILOT_STORE_PAUSE_MS", PAUSE_MS.to_string())
        .stderr(Stdio::piped());
    let mut child = cmd.spawn().unwrap();
    let marker = format!("pause at step {step}");
    let mut found = false;
    for line in BufReader::new(child.stderr.take().unwrap()).lines() {
        if line.unwrap().contains(&marker) {
            found = true;
            break;
        }
    }
    if found {
        std::thread::sleep(Duration::from_millis(rng.below(PAUSE_MS / 2)));
    }
    let _ = child.kill(); // SIGKILL
    child.wait().unwrap();
    found
}

#[test]
fn sigkill_at_random_points_never_leaves_current_incomplete() {
    let seed = std::env::var("STORE_CRASH_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_nanos() as u64
                | 1
        });
    println!("STORE_CRASH_SEED={seed}");
    let mut rng = Rng(seed);
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("store");

    // Time a full install into a fresh store (it copies, loads and activates), to spread
    // the time-based kills over the whole of one.
    let warm = variant(tmp.path(), "warm", "0.0.1");
    let t = Instant::now();
    assert!(
        armpilot(&tmp.path().join("timing"), &["install"], Some(&warm))
            .status()
            .unwrap()
            .success()
    );
    let full = t.elapsed();
    println!("one full install: {:.0} ms", full.as_secs_f64() * 1e3);
    let span_us = (full.as_micros() as u64 * 12 / 10).max(20_000);

    let mut reached = [0usize; 4];
    let (mut rollbacks, mut finished) = (0, 0);
    let mut ever_current = false;
    for i in 0..ITERATIONS {
        let version = format!("1.{i}.0");
        let bundle = variant(tmp.path(), &format!("v{i}"), &version);
        // (A kill between the two swaps leaves previous == current: nothing to roll back.)
        let rollback = i % 5 == 3
            && link(&root, "previous").is_some_and(|p| Some(p) != link(&root, "current"));
        let cmd = if rollback {
            armpilot(&root, &["rollback"], None)
        } else {
            armpilot(&root, &["install"], Some(&bundle))
        };
        let (completed, expect) = if i % 2 == 1 {
            // Odd runs: killed in the pause after a chosen step.
            let (step, expect) = if rollback {
                [STEPS[3], STEPS[4]][rng.below(2) as usize]
            } else {
                STEPS[rng.below(STEPS.len() as u64) as usize]
            };
            (!kill_at_step(cmd, step, &mut rng), Some(expect))
        } else {
            // Even runs: full speed, killed after a random delay.
            let mut child = { cmd }.spawn().unwrap();
            std::thread::sleep(Duration::from_micros(rng.below(span_us)));
            let done = child.try_wait().unwrap().is_some_and(|s| {
                assert!(
                    s.success(),
                    "iteration {i}: the unkilled command failed: {s:?}"
                );
                true
            });
            let _ = child.kill(); // SIGKILL
            child.wait().unwrap();
            (done, None)
        };
        let current = check_links(&root, ever_current);
        ever_current |= current.is_some();
        if completed {
            finished += 1;
        } else if rollback {
            rollbacks += 1;
        } else {
            let stage = stage_reached(&root, &version);
            if let Some(e) = expect {
                assert!(
                    stage >= e,
                    "iteration {i}: killed after step {e}, but the store shows stage {stage}"
                );
            }
            reached[stage] += 1;
        }
        std::fs::remove_dir_all(&bundle).unwrap();
        if i % 10 == 9 {
            // Keep the store small; gc must not touch current or previous either.
            assert!(
                armpilot(&root, &["gc", "--keep", "1"], None)
                    .status()
                    .unwrap()
                    .success()
            );
            check_links(&root, ever_current);
        }
    }
    let summary: Vec<String> = STAGES
        .iter()
        .zip(reached)
        .map(|(s, n)| format!("{s}: {n}"))
        .collect();
    println!(
        "{ITERATIONS} runs: installs killed with the new bundle {}; {rollbacks} rollbacks killed; {finished} finished",
        summary.join(", ")
    );
    assert!(
        reached.iter().sum::<usize>() + rollbacks >= ITERATIONS / 2,
        "most runs should be killed mid-way"
    );

    // The store still works: a full install succeeds and removes staging leftovers.
    let last = variant(tmp.path(), "last", "9.9.9");
    let out = armpilot(&root, &["install"], Some(&last))
        .stdout(Stdio::piped())
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    assert_eq!(check_links(&root, true).as_deref(), Some("9.9.9"));
    assert_eq!(std::fs::read_dir(root.join("staging")).unwrap().count(), 0);
    assert!(
        armpilot(&root, &["status", "--check"], None)
            .status()
            .unwrap()
            .success()
    );
}
