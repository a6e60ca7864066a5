//! `armpilot sim`: the whole product on the simulated board.
//!
//! The bundled model (or `--bundle`), the embedded simulated board (`board/sim.toml`, or
//! `--config`), scripted button presses, for `--seconds` of simulated time — faster than
//! real time unless `--realtime`. Prints the per-stage latency summary and writes a
//! contact sheet PNG of what the camera saw, with the commanded joints as bars.

use crate::cli::model::default_bundle_dir;
use anyhow::{Context, Result, bail};
use armpilot::board::BoardConfig;
use armpilot::buttons::ButtonEvent;
use armpilot::pipeline::{self, Origin};
use armpilot::runtime::simboard::{open_sim, sim_board_config};
use armpilot::runtime::{Runtime, TickOutcome};
use armpilot::sim::ContactSheet;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct SimArgs {
    /// Simulated seconds to run.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Control rate in Hz (default: the model's, 4 Hz as in the paper).
    #[arg(long)]
    pub rate: Option<f32>,
    /// Button presses `TASK@SECONDS` (task 1-based) or `stop@SECONDS`; default `1@1`.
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
    if !(t.is_finite() && t >= 0.0) {
        bail!("--press {s:?}: the time must be >= 0 s");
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
    if let Some(r) = args.rate {
        if !(r.is_finite() && r > 0.0 && r <= 100.0) {
            bail!("--rate {r}: expected a rate in (0, 100] Hz");
        }
        board.control.rate_hz = Some(r);
    }
    if let Some(b) = args.bias {
        if !(b.is_finite() && (0.0..=10.0).contains(&b)) {
            bail!("--bias {b}: expected a bias b in 0..=10");
        }
        board.control.bias = Some(b);
    }
    if !(args.seconds.is_finite() && args.seconds > 0.0 && args.seconds <= 1e6) {
        bail!(
            "--seconds {}: expected a time in (0, 1e6] seconds",
            args.seconds
        );
    }
    let presses = if args.presses.is_empty() {
        vec!["1@1".to_string()]
    } else {
        args.presses.clone()
    };
    let mut script = presses
        .iter()
        .map(|p| parse_press(p))
        .collect::<Result<Vec<_>>>()?;
    script.sort_by_key(|p| p.0);
    let (dir, origin) = match &args.bundle {
        Some(b) => (b.clone(), Origin::CommandLine),
        None => (default_bundle_dir(), Origin::Packaged),
    };
    let pipe = pipeline::prepare(&board, &dir, origin)
        .with_context(|| format!("bundle {}", dir.display()))?;
    let (devices, _sim) = open_sim(&board, &script, args.realtime)?;
    let mut rt = Runtime::new(board.clone(), pipe, devices)?;
    let wall = Instant::now();
    rt.start()?;
    let period = rt.settings().period;
    let total_ticks = (args.seconds / period.as_secs_f64()).ceil().max(1.0) as u64;
    let mut sheet = ContactSheet::new(6, 24, &board.arm);
    let every = (total_ticks / 24).max(1);
    let until = rt.devices().clock.now() + Duration::from_secs_f64(args.seconds);
    let mut n = 0u64;
    while rt.devices().clock.now() < until {
        let outcome = rt.tick()?;
        if outcome == TickOutcome::Commanded
            && n.is_multiple_of(every)
            && let Some(frame) = rt.last_frame()
        {
            let pulses = rt.devices().arm.last_commanded().to_vec();
            sheet.add_labelled(frame, &pulses, n)?;
        }
        n += 1;
        let next = rt.next_deadline();
        rt.devices().clock.sleep_until(next);
    }
    rt.stop()?;
    let took = wall.elapsed();
    let s = rt.stats().counters;
    println!(
        "simulated {:.1} s at {:.1} Hz in {:.2} s wall ({:.1}x real time): {} ticks, {} commands, {} stale, {} overruns",
        args.seconds,
        1.0 / period.as_secs_f64(),
        took.as_secs_f64(),
        args.seconds / took.as_secs_f64(),
        s.ticks,
        s.commands,
        s.stale,
        s.overruns
    );
    println!("per stage, ms p50/p99: {}", rt.summary());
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
