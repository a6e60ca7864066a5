//! `armpilot eval`: success rates of a policy on the paper's tasks in the simulator.
//!
//! `--policy scripted` runs the scripted demonstrators; `--policy DIR` a bundle through the
//! whole runtime. One row per task: successes/N, the 95 % Wilson interval, the median time
//! to success; then, for the tasks with failures, how far they got (the count at each
//! furthest milestone, `Task::milestones`). `--json FILE` writes every episode with its
//! milestone, `--gif DIR` an animated picture of each (`eval::gif`). `--bias B` samples a
//! bundle's mixtures with the paper's bias b instead of the bundle's `mdn.default_bias`
//! (as the board's `control.bias` does on the robot). The exit status says whether the
//! evaluation ran, not whether the policy succeeded.

use anyhow::{Context, Result, bail};
use armpilot::eval::{self, Outcome, Policy, Summary};
use armpilot::model::manifest::Manifest;
use armpilot::runtime::simboard::sim_board_config;
use armpilot::sim::task::Task;
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// `scripted` (the demonstrators) or a bundle directory.
    #[arg(long, default_value = "scripted")]
    pub policy: String,
    /// `all`, or a task number 1..=5.
    #[arg(long, default_value = "all")]
    pub task: String,
    /// Episodes per task.
    #[arg(long, default_value_t = 25)]
    pub episodes: usize,
    /// Seed of the trials (use seeds the training set never saw).
    #[arg(long, default_value_t = 1_000_000)]
    pub seed: u64,
    /// Write every episode's outcome here as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Control rate of a bundle policy, Hz (default: the bundle's).
    #[arg(long)]
    pub rate: Option<f32>,
    /// Sampling bias b of a bundle policy, 0..=10 (default: the bundle's `mdn.default_bias`).
    #[arg(long)]
    pub bias: Option<f32>,
    /// Write an animated GIF of every episode into this directory (created if missing).
    #[arg(long, value_name = "DIR")]
    pub gif: Option<PathBuf>,
    /// Worker threads (default: all cores). The result does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
}

/// The tasks `--task` names.
pub fn parse_tasks(s: &str) -> Result<Vec<Task>> {
    if s == "all" {
        return Ok(Task::ALL.to_vec());
    }
    let n: usize = s
        .parse()
        .with_context(|| format!("--task {s:?}: expected all or a task number 1..=5"))?;
    Task::from_number(n)
        .map(|t| vec![t])
        .with_context(|| format!("--task {n}: tasks are numbered 1..=5"))
}

pub fn run(a: EvalArgs) -> Result<()> {
    let tasks = parse_tasks(&a.task)?;
    if a.episodes == 0 || a.episodes > 100_000 {
        bail!("--episodes {}: expected 1..=100000", a.episodes);
    }
    if let Some(r) = a.rate
        && !(r.is_finite() && r > 0.0 && r <= 100.0)
    {
        bail!("--rate {r}: expected a rate in (0, 100] Hz");
    }
    let bundle = (a.policy != "scripted").then(|| PathBuf::from(&a.policy));
    if let Some(b) = &bundle
        && !b.join("manifest.toml").is_file()
    {
        bail!(
            "--policy {}: expected `scripted` or a bundle directory (no manifest.toml there)",
            b.display()
        );
    }
    let policy = match &bundle {
        Some(b) => Policy::Bundle(b),
        None => Policy::Scripted,
    };
    let mut board = sim_board_config()?;
    if let Some(b) = a.bias {
        if bundle.is_none() {
            bail!(
                "--bias {b}: the scripted demonstrators sample nothing; --bias needs --policy DIR"
            );
        }
        if !(b.is_finite() && (0.0..=10.0).contains(&b)) {
            bail!("--bias {b}: expected a bias b in 0..=10");
        }
        board.control.bias = Some(b);
    }
    let bias = bundle.as_ref().and_then(|d| {
        a.bias.or_else(|| {
            let text = std::fs::read_to_string(d.join("manifest.toml")).ok()?;
            Some(Manifest::parse(&text).ok()?.mdn.default_bias)
        })
    });
    let threads = a
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let total = tasks.len() * a.episodes;
    let wall = Instant::now();
    let tally = Mutex::new(vec![(0usize, 0usize); 5]);
    let progress = |o: &Outcome, done: usize| {
        let mut t = tally.lock().unwrap_or_else(|e| e.into_inner());
        let row = &mut t[o.task.index()];
        row.0 += 1;
        row.1 += usize::from(o.success);
        let per: Vec<String> = tasks
            .iter()
            .map(|k| {
                let (n, s) = t[k.index()];
                format!("T{} {s}/{n}", k.number())
            })
            .collect();
        let el = wall.elapsed().as_secs_f64();
        let eta = el / done as f64 * (total - done) as f64;
        let line = format!(
            "{done}/{total} episodes  {}  {:.0} s, ETA {:.0} s",
            per.join("  "),
            el,
            eta
        );
        super::progress::show(done, total, &line);
    };
    if let Some(d) = &a.gif {
        std::fs::create_dir_all(d)
            .with_context(|| format!("--gif {}: cannot create the directory", d.display()))?;
    }
    let plan = eval::Plan {
        tasks: &tasks,
        episodes: a.episodes,
        seed: a.seed,
        policy,
        rate_hz: a.rate,
        threads,
        gif: a.gif.as_deref(),
    };
    let outcomes = eval::run_all(&board, &plan, &progress)?;
    let rows = eval::summarize(&tasks, &outcomes);
    let b = bias.map_or(String::new(), |b| format!(" · b = {b}"));
    println!(
        "policy {}{b} · {} episodes per task · seed {} · {:.1} s wall on {threads} thread(s)",
        a.policy,
        a.episodes,
        a.seed,
        wall.elapsed().as_secs_f64()
    );
    println!(
        "{:<16} {:>9} {:>7} {:>15} {:>12}",
        "task", "successes", "rate", "95% Wilson", "median time"
    );
    for r in &rows {
        println!(
            "T{} {:<13} {:>4}/{:<4} {:>6.0}% {:>6.0}–{:<6.0}% {:>11}",
            r.task.number(),
            r.task.name(),
            r.successes,
            r.episodes,
            100.0 * r.successes as f64 / r.episodes.max(1) as f64,
            100.0 * r.wilson95.0,
            100.0 * r.wilson95.1,
            r.median_time_s
                .map_or("-".to_string(), |t| format!("{t:.1} s"))
        );
    }
    if rows.iter().any(|r| r.successes < r.episodes) {
        println!("failures by the furthest they got:");
        for r in rows.iter().filter(|r| r.successes < r.episodes) {
            let failed = r.episodes - r.successes;
            let mm = |m: Option<f32>| m.map_or("-".to_string(), |m| format!("{m:.0} mm"));
            let speed = |m: Option<f32>| m.map_or("-".to_string(), |m| format!("{m:.0} mm/s"));
            println!(
                "T{} {:<13} {} | the gripper low: {} of {failed}, median closest {} | a grasp tried: {} of {failed}, median {} off ({} along the reach, {} across; {} beyond it, {} turned past it) at {} (successes {}) | stuck at the furthest: {} of {failed}, median {} before the end",
                r.task.number(),
                r.task.name(),
                milestone_counts(r).join(" · "),
                r.failures_low.1,
                mm(r.failures_low.0),
                r.failures_closed.1,
                mm(r.failures_closed.0),
                mm(r.failures_closed_offset.0[0]),
                mm(r.failures_closed_offset.0[1]),
                r.failures_closed_offset.1[0],
                r.failures_closed_offset.1[1],
                speed(r.closed_speed_mm_s[0]),
                speed(r.closed_speed_mm_s[1]),
                r.failures_stuck_s.1,
                r.failures_stuck_s
                    .0
                    .map_or("-".to_string(), |t| format!("{t:.0} s")),
            );
        }
    }
    if let Some(path) = &a.json {
        std::fs::write(path, to_json(&a, bias, &rows, &outcomes))
            .with_context(|| format!("writing {}", path.display()))?;
        println!("episodes: {}", path.display());
    }
    if let Some(d) = &a.gif {
        println!(
            "pictures: {}/T*-*-seed*-{{success,failure}}.gif",
            d.display()
        );
    }
    Ok(())
}

/// `name count` for each milestone of `r`'s task that some failure stopped at.
fn milestone_counts(r: &Summary) -> Vec<String> {
    r.task
        .milestones()
        .iter()
        .zip(&r.failures_by_milestone)
        .filter(|(_, n)| **n > 0)
        .map(|(m, n)| format!("{m} {n}"))
        .collect()
}

/// `{"policy": …, "bias": b (the one sampled with; `null` for the scripted demonstrators),
/// "seed": …, "tasks": [{"task": 1, "name": …, "episodes": N, "successes": k,
/// "wilson95": [lo, hi], "median_time_s": t, "failures_by_milestone": {"nothing": n, …},
/// "outcomes": [{"seed": …, "success": …, "time_to_success_s": …, "seconds": …,
/// "low_mm": …, "closed_mm": …, "closed_offset_mm": [along, across], "closed_object_mm": [x, y],
/// "closed_speed_mm_s": …, "grasps": n, "reached": "…", "reached_at_s": …}]}]}`
/// (`sim::task::Approach`; `null` where the gripper never came low or never closed;
/// `reached_at_s`: when the furthest milestone was first reached, `null` for "nothing")
fn to_json(a: &EvalArgs, bias: Option<f32>, rows: &[Summary], outcomes: &[Outcome]) -> String {
    let num = |v: Option<f32>| v.map_or("null".to_string(), |t| format!("{t:.3}"));
    let pair = |[a, b]: [f32; 2]| format!("[{a:.3}, {b:.3}]");
    let tasks: Vec<String> = rows
        .iter()
        .map(|r| {
            let eps: Vec<String> = outcomes
                .iter()
                .filter(|o| o.task == r.task)
                .map(|o| {
                    format!(
                        "{{\"seed\": {}, \"success\": {}, \"time_to_success_s\": {}, \"seconds\": {:.3}, \"low_mm\": {}, \"closed_mm\": {}, \"closed_offset_mm\": {}, \"closed_object_mm\": {}, \"closed_speed_mm_s\": {}, \"grasps\": {}, \"reached\": \"{}\", \"reached_at_s\": {}}}",
                        o.seed,
                        o.success,
                        num(o.time_to_success),
                        o.seconds,
                        num(o.approach.low_mm),
                        num(o.approach.closed_mm),
                        o.approach
                            .closed_offset_mm
                            .map_or("null".to_string(), pair),
                        o.approach.closed_object_mm.map_or("null".to_string(), pair),
                        num(o.approach.closed_speed_mm_s),
                        o.approach.grasps,
                        o.task
                            .milestones()
                            .get(usize::from(o.reached))
                            .unwrap_or(&"?"),
                        num(o.reached_at),
                    )
                })
                .collect();
            let by_milestone: Vec<String> = r
                .task
                .milestones()
                .iter()
                .zip(&r.failures_by_milestone)
                .map(|(m, n)| format!("\"{m}\": {n}"))
                .collect();
            format!(
                "{{\"task\": {}, \"name\": \"{}\", \"episodes\": {}, \"successes\": {}, \"wilson95\": [{:.4}, {:.4}], \"median_time_s\": {}, \"failures_by_milestone\": {{{}}}, \"outcomes\": [{}]}}",
                r.task.number(),
                r.task.name(),
                r.episodes,
                r.successes,
                r.wilson95.0,
                r.wilson95.1,
                num(r.median_time_s),
                by_milestone.join(", "),
                eps.join(", ")
            )
        })
        .collect();
    let policy = a.policy.replace('\\', "\\\\").replace('"', "\\\"");
    let bias = bias.map_or("null".to_string(), |b| format!("{b}"));
    format!(
        "{{\"policy\": \"{policy}\", \"bias\": {bias}, \"seed\": {}, \"tasks\": [{}]}}\n",
        a.seed,
        tasks.join(", ")
    )
}
