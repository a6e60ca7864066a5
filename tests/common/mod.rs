//! Shared by the integration tests that run the `armpilot` binary.
#![allow(dead_code)]

use std::process::Command;

/// The built `armpilot` binary as a command. Where the tests run under emulation (the
/// aarch64 CI pass), `ARMPILOT_RUNNER` names the runner, e.g.
/// `qemu-aarch64 -L /usr/aarch64-linux-gnu`, and the binary is started through it.
pub fn armpilot() -> Command {
    let bin = env!("CARGO_BIN_EXE_armpilot");
    match std::env::var("ARMPILOT_RUNNER")
        .ok()
        .filter(|r| !r.trim().is_empty())
    {
        Some(runner) => {
            let mut parts = runner.split_whitespace();
            let mut c = Command::new(parts.next().unwrap_or("env"));
            c.args(parts).arg(bin);
            c
        }
        None => Command::new(bin),
    }
}

/// True where the tests run under an emulator (some system services, e.g. sshd
/// pointing at the binary, are then skipped).
pub fn emulated() -> bool {
    std::env::var("ARMPILOT_RUNNER").is_ok_and(|r| !r.trim().is_empty())
}

/// Three 640×480 PNG frames for a replay camera in `dir`.
pub fn replay_frames(dir: &std::path::Path) {
    std::fs::create_dir_all(dir).unwrap();
    for k in 0..3u32 {
        let img = image::RgbImage::from_fn(640, 480, |x, y| {
            image::Rgb([(x / 3) as u8, (y / 2) as u8, (k * 80) as u8])
        });
        img.save(dir.join(format!("frame{k}.png"))).unwrap();
    }
}

/// `board/al5d.toml` as a robot without hardware: the SSC-32U on `port` (an emulator's
/// pty), a replay camera over frames in `dir/frames`, FIFO buttons at `dir/buttons`, no
/// LEDs, the store in `dir/store`, fast homing. Returns the config's path and the FIFO's.
pub fn robot_board(dir: &std::path::Path, port: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    replay_frames(&dir.join("frames"));
    let fifo = dir.join("buttons");
    let c = std::ffi::CString::new(fifo.display().to_string()).unwrap();
    // SAFETY: mkfifo with a NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let cfg = include_str!("../../board/al5d.toml")
        .replace("port = \"/dev/ssc32\"", &format!("port = {port:?}"))
        .replace("home_speed_us_per_s = 300", "home_speed_us_per_s = 3000")
        .replace(
            "backend = \"v4l2\"",
            &format!(
                "backend = \"replay\"\nreplay_dir = {:?}",
                dir.join("frames")
            ),
        )
        .replace(
            "backend = \"gpio\"",
            &format!("backend = \"fifo\"\nfifo = {:?}", fifo),
        )
        .lines()
        .filter(|l| !l.starts_with("leds = "))
        .collect::<Vec<_>>()
        .join("\n")
        .replace(
            "root = \"/var/lib/armpilot/models\"",
            &format!("root = {:?}", dir.join("store")),
        )
        .replace(
            "dir = \"/var/lib/armpilot/flight\"",
            &format!("dir = {:?}", dir.join("flight")),
        );
    let cfg_path = dir.join("board.toml");
    std::fs::write(&cfg_path, cfg).unwrap();
    (cfg_path, fifo)
}

/// A copy of the bundle at `rel` (relative to the repository) in a fresh temporary
/// directory, to edit: the guard and the copy's path.
pub fn copy_bundle(rel: &str) -> (tempfile::TempDir, std::path::PathBuf) {
    let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(rel);
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("bundle");
    std::fs::create_dir(&dir).unwrap();
    for e in std::fs::read_dir(&src).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dir.join(e.file_name())).unwrap();
    }
    (tmp, dir)
}

/// Edit a bundle's `manifest.toml` as text; the edit must change it.
pub fn edit_manifest(dir: &std::path::Path, f: impl FnOnce(String) -> String) {
    let p = dir.join("manifest.toml");
    let s = std::fs::read_to_string(&p).unwrap();
    let t = f(s.clone());
    assert_ne!(s, t, "the edit must change the manifest");
    std::fs::write(p, t).unwrap();
}

/// The command's stdout, after asserting it succeeded (its stdout and stderr otherwise).
pub fn ok(o: std::process::Output) -> String {
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    stdout
}

/// `(flags, pulses)` of every row of episode `n`'s `steps.csv` in the dataset at `dir`
/// (pulses: base, shoulder, elbow, wrist, wrist rotate, gripper).
pub fn steps(dir: &std::path::Path, n: u32) -> Vec<(u8, [i64; 6])> {
    let csv = std::fs::read_to_string(dir.join(format!("episodes/{n:06}/steps.csv"))).unwrap();
    csv.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let p: Vec<i64> = f[6..12].iter().map(|v| v.parse().unwrap()).collect();
            (f[3].parse().unwrap(), p.try_into().unwrap())
        })
        .collect()
}

/// `armpilot dataset WHAT DIR` (`check`, `info`, ...), run.
pub fn dataset(what: &str, dir: &std::path::Path) -> std::process::Output {
    armpilot()
        .args(["dataset", what])
        .arg(dir)
        .output()
        .unwrap()
}

/// Episode 0's `episode.json` in the dataset at `dir`, as text.
pub fn first_episode_json(dir: &std::path::Path) -> String {
    std::fs::read_to_string(dir.join("episodes/000000/episode.json")).unwrap()
}

/// `armpilot record --sim --out OUT` with `args` after, not yet run.
pub fn record_sim(out: &std::path::Path, args: &[&str]) -> Command {
    let mut c = armpilot();
    c.args(["record", "--sim", "--out"]).arg(out).args(args);
    c
}

/// Every episode's steps.csv and frames.mjpg under a dataset, by name, in order.
pub fn episode_files(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for n in 0.. {
        let e = dir.join(format!("episodes/{n:06}"));
        if !e.exists() {
            break;
        }
        for f in ["steps.csv", "frames.mjpg"] {
            out.push((format!("{n:06}/{f}"), std::fs::read(e.join(f)).unwrap()));
        }
    }
    out
}
