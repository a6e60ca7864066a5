//! `armpilot sim`: the whole product on the simulated board, one episode of a task.
//!
//! The bundled model (or `--bundle`), the embedded simulated board (`board/sim.toml`, or
//! `--config`), the trial of `--task N` (default 1) drawn from `--seed`, the task's button
//! pressed at the start (or `--press`), until the task's test holds, its time limit or
//! `--seconds` — faster than real time unless `--realtime`. The objects move under the
//! arm (`sim::world`). Prints the per-stage latency summary and the outcome, and writes a
//! contact sheet PNG of what the camera saw, with the commanded joints as bars.

use crate::cli::model::default_bundle_dir;
use anyhow::{Context, Result, bail};
use armpilot::board::BoardConfig;
use armpilot::buttons::ButtonEvent;
use armpilot::eval::{Episode, Policy};
use armpilot::runtime::simboard::sim_board_config;
use armpilot::sim::ContactSheet;
use armpilot::sim::task::Task;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The longest simulated run and the latest press, s.
const MAX_SECONDS: f64 = 1e6;

#[derive(clap::Args, Debug)]
pub struct SimArgs {
    /// The task of the episode, 1..=5 (the paper's numbering).
    #[arg(long, default_value_t = 1)]
    pub task: usize,
    /// The trial's seed (where the objects start).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Simulated seconds to run at most (default: the task's time limit).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Control rate in Hz (default: the model's, 4 Hz as in the paper).
    #[arg(long)]
    pub rate: Option<f32>,
    /// Button presses `TASK@SECONDS` (task 1-based) or `stop@SECONDS`; default: the
    /// episode's task at 0 s.
    #[arg(long = "press", value_name = "TASK@S")]
    pub presses: Vec<String>,
    /// Run in real time instead of as fast as possible.
    #[arg(long)]
    pub realtime: bool,
    /// Contact sheet PNG to write.
    #[arg(long, default_value = "target/sim-sheet.png")]
    pub sheet: PathBuf,
    /// Bundle directory (default: the bundled model).
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// Board config (default: the embedded simulated board).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Sampling bias b (default: the model's).
    #[arg(long)]
    pub bias: Option<f32>,
}

/// `2@1.5` → (1.5 s, Task(1)); `stop@9` → (9 s, Stop).
pub fn parse_press(s: &str) -> Result<(Duration, ButtonEvent)> {
    let (what, at) = s
        .split_once('@')
        .with_context(|| format!("--press {s:?}: expected TASK@SECONDS or stop@SECONDS"))?;
    let t: f64 = at
        .parse()
        .with_context(|| format!("--press {s:?}: {at:?} is not a number of seconds"))?;
    if !(t.is_finite() && (0.0..=MAX_SECONDS).contains(&t)) {
        bail!("--press {s:?}: the time must be 0..={MAX_SECONDS} s");
    }
    let e = if what.eq_ignore_ascii_case("stop") {
        ButtonEvent::Stop
    } else {
        let k: u8 = what.parse().with_context(|| {
            format!("--press {s:?}: {what:?} is not a task number (1..) or stop")
        })?;
        if k == 0 {
            bail!("--press {s:?}: tasks are numbered from 1");
        }
        ButtonEvent::Task(k - 1)
    };
    Ok((Duration::from_secs_f64(t), e))
}

pub fn run(args: SimArgs) -> Result<()> {
    let mut board: BoardConfig = match &args.config {
        Some(p) => BoardConfig::load(p)?,
        None => sim_board_config()?,
    };
    if let Some(b) = args.bias {
        if !(b.is_finite() && (0.0..=10.0).contains(&b)) {
            bail!("--bias {b}: expected a bias b in 0..=10");
        }
        board.control.bias = Some(b);
    }
    if let Some(r) = args.rate
        && !(r.is_finite() && r > 0.0 && r <= 100.0)
    {
        bail!("--rate {r}: expected a rate in (0, 100] Hz");
    }
    let task = Task::from_number(args.task)
        .with_context(|| format!("--task {}: tasks are numbered 1..=5", args.task))?;
    let seconds = args.seconds.unwrap_or(task.time_limit().as_secs_f64());
    if !(seconds.is_finite() && seconds > 0.0 && seconds <= MAX_SECONDS) {
        bail!("--seconds {seconds}: expected a time in (0, {MAX_SECONDS}] seconds");
    }
    let mut script = args
        .presses
        .iter()
        .map(|p| parse_press(p))
        .collect::<Result<Vec<_>>>()?;
    if let Some((_, ButtonEvent::Task(k))) = script
        .iter()
        .find(|(_, e)| matches!(e, ButtonEvent::Task(k) if usize::from(*k) >= Task::ALL.len()))
    {
        bail!(
            "--press {}@…: the simulated tasks are numbered 1..={}",
            k + 1,
            Task::ALL.len()
        );
    }
    if script.is_empty() {
        script.push((Duration::ZERO, ButtonEvent::Task(task.index() as u8)));
    }
    script.sort_by_key(|p| p.0);
    let dir = args.bundle.clone().unwrap_or_else(default_bundle_dir);
    let wall = Instant::now();
    let mut ep = Episode::new(
        &board,
        task,
        args.seed,
        Policy::Bundle(&dir),
        args.rate,
        Some(&script),
    )
    .with_context(|| format!("bundle {}", dir.display()))?;
    super::log_ready("bundle prepared, simulated board open, arm homed");
    let rt = ep.runtime().context("a bundle episode has a runtime")?;
    let period = rt.settings().period;
    let total_ticks = (seconds / period.as_secs_f64()).ceil().max(1.0) as u64;
    let mut sheet = ContactSheet::new(6, 24, &board.arm);
    let every = (total_ticks / 24).max(1);
    let until = Duration::from_secs_f64(seconds);
    // Ctrl-C / SIGTERM end the episode like `run` does: stop the runtime, print the
    // summary, write the contact sheet.
    let term = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, term.clone()).context("installing the signal handler")?;
    }
    let mut n = 0u64;
    let outcome = loop {
        if term.load(Ordering::Relaxed) {
            break None;
        }
        let s = ep.step()?;
        if s.ticked {
            let rt = ep.runtime().context("a bundle episode has a runtime")?;
            if s.commanded
                && n.is_multiple_of(every)
                && let Some(frame) = rt.last_frame()
            {
                let pulses = rt.devices().arm.last_commanded().to_vec();
                sheet.add_labelled(frame, &pulses, n)?;
            }
            n += 1;
        }
        if args.realtime {
            let ahead = ep.elapsed().saturating_sub(wall.elapsed());
            std::thread::sleep(ahead);
        }
        if s.done.is_some() || (args.seconds.is_some() && ep.elapsed() >= until) {
            break s.done;
        }
    };
    let took = wall.elapsed();
    let simulated = ep.elapsed().as_secs_f64();
    let rt = ep.runtime_mut().context("a bundle episode has a runtime")?;
    rt.stop()?;
    let s = rt.stats().counters;
    println!(
        "task T{} {} (seed {}): simulated {simulated:.1} s at {:.1} Hz in {:.2} s wall ({:.1}x real time): {} ticks, {} commands, {} stale, {} overruns",
        task.number(),
        task.name(),
        args.seed,
        1.0 / period.as_secs_f64(),
        took.as_secs_f64(),
        simulated / took.as_secs_f64(),
        s.ticks,
        s.commands,
        s.stale,
        s.overruns
    );
    println!("per stage, ms p50/p99: {}", rt.summary());
    match outcome {
        Some(o) if o.success => println!(
            "outcome: success after {:.1} s",
            o.time_to_success.unwrap_or(o.seconds)
        ),
        Some(o) => println!(
            "outcome: failure (not done within the {:.0} s limit)",
            o.seconds
        ),
        None if term.load(Ordering::Relaxed) => {
            println!("outcome: none (interrupted by a signal at {simulated:.1} s simulated)")
        }
        None => println!("outcome: none yet (stopped at --seconds {seconds})"),
    }
    if let Some(parent) = args.sheet.parent() {
        std::fs::create_dir_all(parent).ok();
    }
    if sheet.is_empty() {
        println!("no commanded ticks: no contact sheet written (press a task with --press 1@1)");
    } else {
        sheet
            .write(&args.sheet)
            .with_context(|| format!("writing the contact sheet {}", args.sheet.display()))?;
        println!(
            "contact sheet: {} ({} frames)",
            args.sheet.display(),
            sheet.len()
        );
    }
    Ok(())
}
