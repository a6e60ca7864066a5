//! `armpilot record --sim --scene-seconds S`: each episode stops after its first S
//! seconds, unmarked — a scene (where the objects stood, and the pictures of them) for an
//! encoder's training, not a demonstration. A scene is the start of the demonstration the
//! same seed records whole; bad values are refused naming the flag, before anything is
//! written.

mod common;

use common::ok;
use std::path::Path;
use std::process::Output;

fn record(out: &Path, extra: &[&str]) -> Output {
    common::record_sim(out, &["--task", "1", "--episodes", "1", "--seed", "5"])
        .args(["--threads", "1"])
        .args(extra)
        .output()
        .unwrap()
}

fn json(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&common::first_episode_json(dir)).unwrap()
}

#[test]
fn record_sim_scene_seconds_keeps_the_demonstrations_first_half_second_unmarked() {
    let tmp = tempfile::tempdir().unwrap();
    let (whole, scene) = (tmp.path().join("whole"), tmp.path().join("scene"));
    ok(record(&whole, &[]));
    let s = ok(record(&scene, &["--scene-seconds", "0.5"]));
    assert!(s.contains("recorded 1 episodes (0 marked success)"), "{s}");
    let (w, c) = (json(&whole), json(&scene));
    assert_eq!(w["outcome"], "success");
    assert_eq!(c["outcome"], "unmarked", "the judge never saw it end");
    assert_eq!(c["source"], "sim-scripted-scene");
    assert_eq!(c["objects"], w["objects"], "the same trial's places");
    assert!(c["objects"].as_array().is_some_and(|o| o.len() == 2));
    let n = c["steps"].as_u64().unwrap() as usize;
    assert!((14..=16).contains(&n), "{n} steps at 30 Hz in 0.5 s");
    assert!(c["duration_s"].as_f64().unwrap() < 0.55);
    let (rw, rc) = (common::steps(&whole, 0), common::steps(&scene, 0));
    assert!(rw.len() > 10 * n, "the whole episode runs on");
    assert_eq!(rc, rw[..n], "the scene is the demonstration's start");
    let frames = |d: &Path| std::fs::read(d.join("episodes/000000/frames.mjpg")).unwrap();
    let (fw, fc) = (frames(&whole), frames(&scene));
    assert!(!fc.is_empty() && fw.starts_with(&fc), "the same pictures");
    let s = ok(common::dataset("check", &scene));
    assert!(s.contains("every step ok"), "{s}");
}

#[test]
fn record_refuses_a_scene_length_it_cannot_record_naming_the_flag() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("d");
    for bad in ["0", "0.05", "11", "nan", "-1"] {
        let o = record(&d, &[&format!("--scene-seconds={bad}")]);
        assert!(!o.status.success(), "{bad} accepted");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(
            e.contains("--scene-seconds") && e.contains("0.1..=10 s"),
            "{bad}: {e}"
        );
        assert!(!e.contains("panicked"), "{e}");
        assert!(!d.exists(), "nothing written for {bad}");
    }
    let bundle = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default");
    let o = common::record_sim(&d, &["--scene-seconds", "1", "--takeover"])
        .arg(&bundle)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--scene-seconds with --takeover"), "{e}");
    assert!(!d.exists(), "nothing written");
    let o = common::armpilot()
        .args([
            "record",
            "--out",
            d.to_str().unwrap(),
            "--scene-seconds",
            "1",
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--scene-seconds 1 is for --sim"), "{e}");
    assert!(!d.exists(), "nothing written");
}
