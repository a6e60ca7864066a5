//! `armpilot record --sim` and `armpilot dataset`: recorded datasets check, are the same
//! for any thread count, survive SIGKILL, stop cleanly when the disk fills. DART pushes and
//! the policy's takeovers are in record_takeover.rs.

mod common;

use common::{episode_files, record_sim as record};

use std::os::unix::process::CommandExt;
use std::time::{Duration, Instant};

#[test]
fn record_sim_writes_a_dataset_that_checks_and_is_the_same_on_any_thread_count() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let common = ["--task", "4", "--episodes", "2", "--seed", "8"];
    let s = common::ok(
        record(&a, &common)
            .args(["--threads", "1"])
            .output()
            .unwrap(),
    );
    assert!(s.contains("recorded 2 episodes (2 marked success)"), "{s}");
    assert!(s.contains("bytes per frame"), "{s}");
    common::ok(
        record(&b, &common)
            .args(["--threads", "2"])
            .output()
            .unwrap(),
    );
    let (fa, fb) = (episode_files(&a), episode_files(&b));
    assert_eq!(fa.len(), 4);
    for ((na, da), (nb, db)) in fa.iter().zip(&fb) {
        assert_eq!(na, nb);
        assert!(da == db, "{na} differs between 1 and 2 threads");
    }
    let s = common::ok(common::dataset("check", &a));
    assert!(s.contains("2 episodes, every step ok"), "{s}");
    let s = common::ok(common::dataset("info", &a));
    assert!(
        s.contains("T4 close_pliers") && s.contains("total 2 episodes"),
        "{s}"
    );
    // Appending continues the numbering; a different task set would be refused.
    common::ok(
        record(&a, &["--task", "1", "--episodes", "1", "--seed", "9"])
            .output()
            .unwrap(),
    );
    assert!(a.join("episodes/000002").is_dir());
    let s = common::ok(common::dataset("info", &a));
    assert!(s.contains("total 3 episodes"), "{s}");
}

#[test]
fn record_sim_killed_mid_episode_keeps_every_finished_episode() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("d");
    let mut child = record(&d, &["--task", "1", "--episodes", "50", "--threads", "1"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while !d.join("episodes/000001").exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no episode recorded"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // Somewhere inside the next episode.
    std::thread::sleep(Duration::from_millis(300));
    child.kill().unwrap();
    child.wait().unwrap();
    let s = common::ok(common::dataset("check", &d));
    assert!(s.contains("every step ok"), "{s}");
    let s = common::ok(common::dataset("info", &d));
    assert!(
        s.contains("unfinished recording"),
        "the killed episode is hidden: {s}"
    );
    // The next append removes the leftover and goes on.
    common::ok(
        record(&d, &["--task", "2", "--episodes", "1"])
            .output()
            .unwrap(),
    );
    let s = common::ok(common::dataset("info", &d));
    assert!(!s.contains("unfinished"), "{s}");
    common::ok(common::dataset("check", &d));
}

#[test]
fn record_sim_stops_cleanly_when_a_file_cannot_grow() {
    // RLIMIT_FSIZE makes writes past 1.8 MB fail (EFBIG), as a full disk makes them fail
    // (ENOSPC): T1's episode fits, T2's frames do not.
    if common::emulated() {
        return; // qemu-user applies the limit to its own files too
    }
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("d");
    let mut c = record(&d, &["--task", "all", "--episodes", "1", "--seed", "3"]);
    c.args(["--threads", "1"]);
    // SAFETY: only async-signal-safe calls (setrlimit, signal) between fork and exec.
    unsafe {
        c.pre_exec(|| {
            let lim = libc::rlimit {
                rlim_cur: 1_800_000,
                rlim_max: 1_800_000,
            };
            libc::setrlimit(libc::RLIMIT_FSIZE, &lim);
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            Ok(())
        });
    }
    let o = c.output().unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains(".recording-000001/frames.mjpg") && e.contains("writing"),
        "{e}"
    );
    assert!(!e.contains("panicked"), "{e}");
    let s = common::ok(common::dataset("check", &d));
    assert!(s.contains("1 episodes, every step ok"), "{s}");
    let s = common::ok(common::dataset("info", &d));
    assert!(
        !s.contains("unfinished"),
        "the failed episode removed itself: {s}"
    );
}

#[test]
fn record_refuses_to_start_on_a_nearly_full_disk_and_bad_arguments() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("d");
    let o = record(&d, &["--min-free-mib", "100000000000"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("MiB free on its disk"), "{e}");
    assert!(!d.exists(), "nothing written");
    let o = record(&d, &["--task", "7"]).output().unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("--task 7"));
    for bad in ["-1", "NaN", "500"] {
        let o = record(&d, &[&format!("--perturb-us={bad}")])
            .output()
            .unwrap();
        assert!(!o.status.success());
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(
            e.contains("--perturb-us") && e.contains("0..=200"),
            "{bad}: {e}"
        );
        assert!(!d.exists(), "{bad}: nothing written");
    }
    let o = common::dataset("check", &tmp.path().join("none"));
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("none/dataset.json") && e.contains("reading"),
        "{e}"
    );
}
