//! `armpilot record`: demonstrations into a dataset — by teleoperation on the robot (a
//! gamepad or the terminal's keyboard), or `--sim` by the simulator's scripted
//! demonstrators (`record_sim.rs`).

use anyhow::{Context, Result, bail};
use armpilot::board::BoardConfig;
use armpilot::dataset::{self, Dataset};
use armpilot::record::assist::{Assist, Driver, HAND_BACK_AFTER};
use armpilot::record::robot::{Event, Recorder};
use armpilot::teleop::TeleopInput;
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

#[derive(clap::Args, Debug)]
pub struct RecordArgs {
    /// Record the simulator's scripted demonstrators (the simulated board).
    #[arg(long)]
    pub sim: bool,
    /// The board config (teleoperation on the robot).
    #[arg(long, default_value = "/etc/armpilot/al5d.toml")]
    pub config: PathBuf,
    /// Teleoperate with the terminal's keyboard (this terminal, or the tty given).
    #[arg(long, value_name = "TTY", num_args = 0..=1, default_missing_value = "/dev/tty")]
    pub keyboard: Option<PathBuf>,
    /// Teleoperate with this gamepad (`/dev/input/event*`; default: the first found).
    #[arg(long, value_name = "DEVICE")]
    pub gamepad: Option<PathBuf>,
    /// Task names in one-hot order (default: the paper's five).
    #[arg(long, value_delimiter = ',')]
    pub tasks: Vec<String>,
    /// The dataset directory (created, or appended to).
    #[arg(long)]
    pub out: PathBuf,
    /// `--sim`: `all`, or a task number 1..=5.
    #[arg(long, default_value = "all")]
    pub task: String,
    /// `--sim`: episodes per task.
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// `--sim`: seed of the trials (evaluate with another).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// `--sim`: worker threads (default: all cores). The dataset does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// `--sim`: push the demonstrator off course in bursts of this many µs (σ, per arm
    /// joint; DART) and flag the pushed steps, so a policy learns corrections. 0: never.
    #[arg(long, default_value_t = 0.0)]
    pub perturb_us: f32,
    /// `--sim`: miss each episode's first grasp (T1's wrap, T5's towel), this many mm beyond
    /// the object's edge in a direction drawn per episode, and grasp again: the demonstrator comes down
    /// beside the object, closes on nothing, then opens, moves over it low and takes it.
    /// The miss is flagged like the pushes, so a policy learns to try again after a miss,
    /// not to miss. 0: never.
    #[arg(long, value_name = "MM", default_value_t = 0.0)]
    pub miss_grasp: f32,
    /// `--sim`: T1's grasps come in low, at this height above the table (20..=80 mm):
    /// at the travel height to 30 mm beyond the wrap's edge, down, in over the wrap, down
    /// and close — where one camera shows the fingers and the wrap side by side. 0: straight
    /// down from the 85 mm travel height.
    #[arg(long, value_name = "MM", default_value_t = 0.0)]
    pub low_approach: f32,
    /// `--sim`: let this trained bundle take the arm joints from the demonstrator in bursts
    /// of 0.5–1.5 s after 1.5–3.5 s of the demonstrator (its own mistakes as the
    /// disturbance; the demonstrator's way back, the targets: DAgger) and flag its steps
    /// like the pushes.
    #[arg(long, value_name = "BUNDLE")]
    pub takeover: Option<PathBuf>,
    /// `--sim --takeover`: the bundle drives the gripper too (the arm joints only by
    /// default: a dropped object leaves the demonstrator nothing to show).
    #[arg(long)]
    pub takeover_gripper: bool,
    /// `--sim --takeover`: the demonstrator's time between bursts, `MIN,MAX` seconds
    /// (drawn uniformly; the first from the episode's start) [default: 1.5,3.5].
    #[arg(long, value_name = "MIN,MAX", value_parser = parse_range_s, allow_hyphen_values = true)]
    pub takeover_gap: Option<(f32, f32)>,
    /// `--sim --takeover`: the policy's time at the arm, `MIN,MAX` seconds. Longer bursts
    /// let it drift as far as it does in an evaluation before the demonstrator takes over
    /// [default: 0.5,1.5].
    #[arg(long, value_name = "MIN,MAX", value_parser = parse_range_s, allow_hyphen_values = true)]
    pub takeover_burst: Option<(f32, f32)>,
    /// `--sim --takeover`: instead of bursts, the policy drives from the episode's start,
    /// the gripper too, until it first closes the fingers from open; the demonstrator takes
    /// over before that close reaches the arm (the correction of where it was about to
    /// grasp) and drives to the end.
    #[arg(long)]
    pub takeover_until_close: bool,
    /// `--sim --takeover`: instead of bursts, the policy drives from the episode's start,
    /// the gripper too, until the trial has made no progress for SECONDS (its furthest
    /// milestone unchanged, as `armpilot eval` counts them); the demonstrator takes over
    /// from there and drives to the end (the way on from where the policy gets stuck).
    #[arg(long, value_name = "SECONDS")]
    pub takeover_until_stuck: Option<f32>,
    /// On the robot: let this trained bundle drive every recorded episode; move the stick
    /// (or a motion key) to take over, let go for a second to hand back. The policy's
    /// steps are flagged, your corrections are the labels (HG-DAgger).
    #[arg(long, value_name = "BUNDLE")]
    pub assist: Option<PathBuf>,
    /// `--sim`: crop the stored pictures to `X0,Y0,X1,Y1` (fractions of the 640×480
    /// camera frame) before the resize to 128×128, as a board's `camera.crop` does on the
    /// robot: more pixels on the table, none on the wall. The crop is the dataset's (a
    /// bundle trained on it carries it in its manifest); a `--takeover` bundle still sees
    /// the frame its own manifest crops.
    #[arg(long, value_name = "X0,Y0,X1,Y1", value_parser = parse_crop)]
    pub crop: Option<[f32; 4]>,
    /// `--sim`: stop each episode after its first SECONDS (0.1..=10), unmarked, `-scene` in
    /// its source: many short episodes are many scenes, each saying where its objects stood
    /// (`objects`), for an encoder's training (the trainer's `--scenes`), not a controller's.
    #[arg(long, value_name = "SECONDS")]
    pub scene_seconds: Option<f32>,
    /// Refuse to start with less free space than this on the dataset's disk, MiB.
    #[arg(long, default_value_t = 200)]
    pub min_free_mib: u64,
}

/// `X0,Y0,X1,Y1`: four fractions of the camera frame, checked as every crop is
/// ([`armpilot::frame::crop_is_valid`]).
fn parse_crop(s: &str) -> Result<[f32; 4], String> {
    let bad = || {
        format!(
            "{s:?}: expected X0,Y0,X1,Y1, {}, e.g. 0,0.25,0.78125,0.875",
            armpilot::frame::CROP_EXPECTED
        )
    };
    let v: Vec<f32> = s
        .split(',')
        .map(|x| x.trim().parse::<f32>().ok().filter(|v| v.is_finite()))
        .collect::<Option<_>>()
        .ok_or_else(bad)?;
    let c: [f32; 4] = v.try_into().map_err(|_| bad())?;
    if !armpilot::frame::crop_is_valid(c) {
        return Err(bad());
    }
    Ok(c)
}

/// `MIN,MAX` seconds: two finite numbers (their order and bounds are checked with the rest
/// of the takeover, [`armpilot::eval::episode::TakeoverTiming::check`]).
fn parse_range_s(s: &str) -> Result<(f32, f32), String> {
    let bad = || format!("{s:?}: expected MIN,MAX in seconds, e.g. 2,5");
    let (lo, hi) = s.split_once(',').ok_or_else(bad)?;
    let num = |x: &str| x.trim().parse::<f32>().ok().filter(|v| v.is_finite());
    Ok((num(lo).ok_or_else(bad)?, num(hi).ok_or_else(bad)?))
}

/// `armpilot record`: `--sim`, or teleoperation on the robot.
pub fn record(a: RecordArgs) -> Result<()> {
    if a.sim {
        if let Some(b) = &a.assist {
            bail!(
                "--assist {} is for the robot (a person takes over); in the simulator use --takeover",
                b.display()
            );
        }
        #[cfg(feature = "sim")]
        return super::record_sim::record_sim(a);
        #[cfg(not(feature = "sim"))]
        bail!("record --sim: this armpilot is built without the simulator (cargo feature sim)");
    }
    if a.takeover.is_some()
        || a.takeover_gripper
        || a.takeover_gap.is_some()
        || a.takeover_burst.is_some()
        || a.takeover_until_close
        || a.takeover_until_stuck.is_some()
        || a.perturb_us != 0.0
        || a.miss_grasp != 0.0
        || a.low_approach != 0.0
    {
        bail!(
            "--takeover (and its --takeover-* options), --perturb-us, --miss-grasp and --low-approach need --sim: on the robot the person teleoperating is the teacher"
        );
    }
    if let Some(s) = a.scene_seconds {
        bail!(
            "--scene-seconds {s} is for --sim: on the robot an episode ends when you stop it (nothing there says where the objects stood)"
        );
    }
    if let Some(c) = a.crop {
        bail!(
            "--crop {c:?} is for --sim: on the robot the board's camera.crop ({}) crops the pictures",
            a.config.display()
        );
    }
    let text = std::fs::read_to_string(&a.config).with_context(|| {
        format!(
            "--config {}: cannot read the board config",
            a.config.display()
        )
    })?;
    let board = BoardConfig::parse(&text, &a.config.display().to_string())?;
    let free = dataset::free_bytes(&a.out)
        .with_context(|| format!("--out {}: cannot tell the free space", a.out.display()))?;
    let min_free = a.min_free_mib.saturating_mul(1 << 20);
    if free < min_free {
        bail!(
            "--out {}: only {} MiB free on its disk, --min-free-mib is {}: free some space or record elsewhere",
            a.out.display(),
            free >> 20,
            a.min_free_mib
        );
    }
    use sha2::Digest;
    let sha = hex::encode(sha2::Sha256::digest(text.as_bytes()));
    let names: Vec<&str> = if a.tasks.is_empty() {
        armpilot::record::PAPER_TASKS.to_vec()
    } else {
        a.tasks.iter().map(String::as_str).collect()
    };
    // Before any device opens: a bundle that cannot assist is refused with the arm still.
    let assist = match &a.assist {
        Some(dir) => {
            let tasks: Vec<String> = names.iter().map(|n| n.to_string()).collect();
            Some(Assist::new(&board, dir, &tasks)?)
        }
        None => None,
    };
    let input: Box<dyn TeleopInput> = match (&a.keyboard, &a.gamepad) {
        (Some(tty), _) => Box::new(armpilot::teleop::keyboard::Keyboard::open(Some(tty))?),
        (None, Some(dev)) => Box::new(armpilot::teleop::gamepad::Gamepad::open(Some(dev.clone()))?),
        (None, None) if board.teleop.device.is_some() => Box::new(
            armpilot::teleop::gamepad::Gamepad::open(board.teleop.device.clone())?,
        ),
        (None, None) => match armpilot::teleop::gamepad::Gamepad::open(None) {
            Ok(g) => Box::new(g),
            Err(e) => {
                log::warn!("{e}; using the keyboard of this terminal");
                Box::new(armpilot::teleop::keyboard::Keyboard::open(None)?)
            }
        },
    };
    let fps = board.camera.fps as f32;
    let meta = armpilot::record::dataset_meta(&board, &names, fps, sha);
    let ds = Dataset::create_or_append(&a.out, meta)?;
    eprint!(
        "recording into {} with {}: Enter (or A) starts/stops an episode, Backspace (B) discards, y/n (Y/X) mark, 1-9 task, h home, Esc quits\r\n",
        a.out.display(),
        input.name()
    );
    let devices = armpilot::runtime::devices::open_real(&board)?;
    let mut rec = Recorder::new(board, devices, input, ds, min_free)?;
    if let Some(assist) = assist {
        eprint!(
            "--assist {}: the policy drives each episode; move to take over, let go {} s to hand back\r\n",
            assist.pipeline().dir().display(),
            HAND_BACK_AFTER.as_secs_f32()
        );
        rec = rec.with_assist(assist);
    }
    let term = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, term.clone()).context("installing the signal handler")?;
    }
    let clock = rec.devices().clock.clone();
    // One tick per camera frame.
    let period = Duration::from_secs_f32(1.0 / fps.max(1.0));
    let mut next = clock.now();
    let mut next_line = next;
    while !term.load(Ordering::Relaxed) {
        match rec.tick()? {
            Event::Quit => break,
            Event::Kept(n, steps) => eprint!("\r\x1b[Kepisode {n:06} kept ({steps} steps)\r\n"),
            Event::Discarded(n) => eprint!("\r\x1b[Kepisode {n:06} discarded\r\n"),
            Event::Marked(n, o) => eprint!("\r\x1b[Kepisode {n:06} marked {o:?}\r\n"),
            Event::DiskFull => eprint!("\r\x1b[Kdisk nearly full: not recording\r\n"),
            Event::Started(_) | Event::None => {}
        }
        let now = clock.now();
        if now >= next_line {
            next_line = now + Duration::from_secs(1);
            status_line(&rec);
        }
        next += period;
        if next < now {
            next = now;
        }
        clock.sleep_until(next);
    }
    if let Event::Kept(n, steps) = rec.stop()? {
        eprint!("\r\x1b[Kepisode {n:06} kept ({steps} steps)\r\n");
    }
    eprint!("\r\n");
    Ok(())
}

/// `T1 pick_place · 12 episodes (T1 5, T2 7) · REC 000012 8.2 s 246 frames · 1.2 GB free`
fn status_line(rec: &Recorder) {
    let ds = rec.dataset();
    let count = ds.episodes().map_or(0, |e| e.len());
    let task = rec.task();
    let name = ds
        .meta()
        .tasks
        .get(task as usize - 1)
        .map_or("?", String::as_str);
    let state = match rec.recording() {
        Some((n, steps, bytes, secs)) => format!(
            "REC {n:06} {secs:.1} s {steps} frames {:.1} MB",
            bytes as f64 / 1e6
        ),
        None => "idle".to_string(),
    };
    let state = match rec.driver() {
        Some(Driver::Policy) => format!("{state} · policy driving"),
        Some(Driver::Operator) => format!("{state} · you drive"),
        None => state,
    };
    let free = rec.free_bytes();
    let free = if free == u64::MAX {
        "?".to_string()
    } else {
        format!("{:.1} GB", free as f64 / 1e9)
    };
    let mut e = std::io::stderr().lock();
    let _ = write!(
        e,
        "\r\x1b[KT{task} {name} · {count} episodes · {state} · {free} free"
    );
    let _ = e.flush();
}
