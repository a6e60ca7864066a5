//! The flight recorder: a run on the simulated board writes its last seconds on request
//! (SIGUSR1's flag) and on a lost link; `replay` reproduces every sample bit for bit, and
//! reports a tampered input or a changed bundle at the right tick.

mod common;

use armpilot::buttons::ButtonEvent;
use armpilot::clock::Clock;
use armpilot::model::hash::sha256_file;
use armpilot::runtime::Runtime;
use armpilot::runtime::replay::replay;
use armpilot::runtime::simboard::{SimBoard, open_sim, sim_board_config};
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

fn default_bundle() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/seeded")
}

fn pose_bundle() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pose-bundle")
}

fn start(flight_dir: &Path) -> (Runtime, SimBoard) {
    start_with(flight_dir, &default_bundle())
}

fn start_with(flight_dir: &Path, bundle: &Path) -> (Runtime, SimBoard) {
    let mut board = sim_board_config().unwrap();
    board.recorder.seconds = 3.0; // 12 ticks at 4 Hz
    board.recorder.clamp_burst = 0; // the untrained default model is rate-limited all the time
    board.recorder.dir = flight_dir.to_path_buf();
    let pipe = armpilot::pipeline::prepare(&board, bundle, armpilot::pipeline::Origin::CommandLine)
        .unwrap();
    let (dev, sim) = open_sim(
        &board,
        &[(Duration::from_millis(500), ButtonEvent::Task(1))],
        false,
    )
    .unwrap();
    let mut rt = Runtime::new(board, pipe, dev).unwrap();
    rt.start().unwrap();
    (rt, sim)
}

fn run_until(rt: &mut Runtime, t: Duration) {
    let clock = rt.devices().clock.clone();
    while clock.now() < t {
        rt.tick().unwrap();
        clock.sleep_until(rt.next_deadline());
    }
}

/// Wait for episode `n` of the flight dataset to be written.
fn episode(dir: &Path, n: u32) -> PathBuf {
    let p = dir.join("episodes").join(format!("{n:06}"));
    let t = Instant::now();
    while !p.join("episode.json").exists() {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "no flight episode {n}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    p
}

#[test]
fn a_dump_replays_bit_for_bit_and_a_change_is_found_at_its_tick() {
    let tmp = tempfile::tempdir().unwrap();
    let fdir = tmp.path().join("flight");
    let (mut rt, sim) = start(&fdir);
    run_until(&mut rt, Duration::from_secs(6));
    rt.dump_flag().store(true, Ordering::Relaxed); // what SIGUSR1 does
    run_until(&mut rt, Duration::from_millis(6250));
    let ep = episode(&fdir, 0);
    assert_eq!(rt.flight().unwrap().dumps, 1);

    // The dataset episode checks like any other, with the recorder's files beside it.
    let meta = std::fs::read_to_string(ep.join("flight.json")).unwrap();
    assert!(meta.contains("\"reason\": \"sigusr1\""), "{meta}");
    let out = common::armpilot()
        .args(["dataset", "check"])
        .arg(&fdir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let r = replay(&ep, None).unwrap();
    assert_eq!(r.ticks, 12, "3 s at 4 Hz");
    assert_eq!(r.divergence, None, "{r:?}");

    // The CLI says the same.
    let out = common::armpilot().arg("replay").arg(&ep).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("bit for bit"),
        "{text}"
    );

    // One input value changed at tick 5: the replay differs there, not before.
    let copy = tmp.path().join("tampered");
    std::fs::create_dir(&copy).unwrap();
    for e in std::fs::read_dir(&ep).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), copy.join(e.file_name())).unwrap();
    }
    let mut inputs = std::fs::read(copy.join("inputs.f32")).unwrap();
    let per_tick = inputs.len() / 12;
    for b in &mut inputs[5 * per_tick..5 * per_tick + 4096] {
        *b ^= 0x40;
    }
    std::fs::write(copy.join("inputs.f32"), inputs).unwrap();
    let r = replay(&copy, None).unwrap();
    assert_eq!(r.divergence.as_ref().map(|d| d.tick), Some(5), "{r:?}");

    // A bundle with other weights (one MDN head bias changed): different from tick 0.
    let other = changed_bundle(tmp.path());
    let r = replay(&ep, Some(&other)).unwrap();
    let d = r.divergence.expect("a changed bundle must diverge");
    assert_eq!(d.tick, 0, "{d:?}");
    let out = common::armpilot()
        .arg("replay")
        .arg(&ep)
        .arg("--bundle")
        .arg(&other)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stdout).contains("DIVERGES at tick 0"));

    // A lost servo link also dumps (the ring refilled since).
    run_until(&mut rt, Duration::from_secs(10));
    sim.link.set_link_down(true);
    run_until(&mut rt, Duration::from_secs(11));
    sim.link.set_link_down(false);
    let ep1 = episode(&fdir, 1);
    assert!(
        std::fs::read_to_string(ep1.join("flight.json"))
            .unwrap()
            .contains("link-lost")
    );
    assert_eq!(replay(&ep1, None).unwrap().divergence, None);
    rt.stop().unwrap();
}

/// Columns `name0..` (or `y_<joint>`) of a CSV file, per row.
fn csv_columns(path: &Path, starts: &str) -> Vec<Vec<f32>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let cols: Vec<usize> = (0..head.len())
        .filter(|&i| head[i].starts_with(starts))
        .collect();
    assert!(!cols.is_empty(), "{}: no {starts}* columns", path.display());
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            cols.iter().map(|&c| f[c].parse().unwrap()).collect()
        })
        .collect()
}

#[test]
fn a_pose_bundle_is_fed_the_last_commanded_pulses_and_replays_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let fdir = tmp.path().join("flight");
    let (mut rt, _sim) = start_with(&fdir, &pose_bundle());
    run_until(&mut rt, Duration::from_secs(6));
    rt.dump_flag().store(true, Ordering::Relaxed);
    run_until(&mut rt, Duration::from_millis(6250));
    let ep = episode(&fdir, 0);
    rt.stop().unwrap();

    // Each tick's pose block is the previous tick's command after the safety stage, in
    // model units (steps.csv's y columns are that command, to 6 decimals).
    let poses = csv_columns(&ep.join("policy.csv"), "pose");
    let commanded = csv_columns(&ep.join("steps.csv"), "y_");
    assert_eq!(poses.len(), 12);
    assert_eq!(commanded.len(), 12);
    for k in 1..12 {
        for j in 0..6 {
            assert!(
                (poses[k][j] - commanded[k - 1][j]).abs() < 2e-6,
                "tick {k} joint {j}: pose {} but the previous command was {}",
                poses[k][j],
                commanded[k - 1][j]
            );
        }
    }
    assert!(
        poses[1].iter().all(|p| *p > 0.2),
        "a real arm pose: {:?}",
        poses[1]
    );

    let r = replay(&ep, None).unwrap();
    assert_eq!((r.ticks, r.divergence.clone()), (12, None), "{r:?}");

    // The pose is an input the network uses: another pose at tick 7 changes tick 7.
    let copy = tmp.path().join("other-pose");
    std::fs::create_dir(&copy).unwrap();
    for e in std::fs::read_dir(&ep).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), copy.join(e.file_name())).unwrap();
    }
    let csv = std::fs::read_to_string(copy.join("policy.csv")).unwrap();
    let head: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let at = head.iter().position(|c| *c == "pose0").unwrap();
    let edited: Vec<String> = csv
        .lines()
        .enumerate()
        .map(|(i, l)| {
            let mut f: Vec<String> = l.split(',').map(str::to_string).collect();
            if i == 8 {
                f[at] = "0.3".into();
            }
            f.join(",")
        })
        .collect();
    std::fs::write(copy.join("policy.csv"), edited.join("\n") + "\n").unwrap();
    let r = replay(&copy, None).unwrap();
    assert_eq!(r.divergence.map(|d| d.tick), Some(7));
}

/// The seeded bundle with the MDN head's mean biases moved by 0.01 (hash updated; its
/// golden vectors no longer match, which replay does not check).
fn changed_bundle(tmp: &Path) -> PathBuf {
    use prost::Message;
    let dir = tmp.join("changed");
    std::fs::create_dir(&dir).unwrap();
    for e in std::fs::read_dir(default_bundle()).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dir.join(e.file_name())).unwrap();
    }
    let path = dir.join("controller.onnx");
    let mut m = tract_onnx::pb::ModelProto::decode(&std::fs::read(&path).unwrap()[..]).unwrap();
    let g = m.graph.as_mut().unwrap();
    let bias = g
        .initializer
        .iter_mut()
        .find(|t| t.name.ends_with("head.bias"))
        .unwrap();
    // Every mixture mean (the first 50 of the head's 150 outputs) moves by 0.01.
    if bias.raw_data.is_empty() {
        bias.float_data[..50].iter_mut().for_each(|v| *v += 0.01);
    } else {
        for k in 0..50 {
            let at = 4 * k..4 * k + 4;
            let v = f32::from_le_bytes(bias.raw_data[at.clone()].try_into().unwrap()) + 0.01;
            bias.raw_data[at].copy_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(&path, m.encode_to_vec()).unwrap();
    let h = sha256_file(&path).unwrap();
    let mp = dir.join("manifest.toml");
    let text: String = std::fs::read_to_string(&mp)
        .unwrap()
        .lines()
        .map(|l| {
            if l.starts_with("\"controller.onnx\" = ") {
                format!("\"controller.onnx\" = \"{h}\"")
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(mp, text).unwrap();
    dir
}
