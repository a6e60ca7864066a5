//! `armpilot record --sim`: the simulator's scripted demonstrators into a dataset.

use super::record::RecordArgs;
use anyhow::{Context, Result, bail};
use armpilot::dataset::{self, Dataset, EpisodeMeta};
use std::path::Path;
use std::sync::Mutex;
use std::time::Instant;

/// `armpilot record --sim`: the scripted demonstrators into a dataset.
pub fn record_sim(a: RecordArgs) -> Result<()> {
    use armpilot::eval::episode::{TakeoverHow, TakeoverTiming};
    use armpilot::record::{dataset_meta, sim};
    use armpilot::runtime::simboard::{SIM_TOML, sim_board_config};
    use armpilot::sim::task::Task;
    use sha2::Digest;
    let tasks = super::eval::parse_tasks(&a.task)?;
    if a.episodes == 0 || a.episodes > 100_000 {
        bail!("--episodes {}: expected 1..=100000", a.episodes);
    }
    if !(0.0..=200.0).contains(&a.perturb_us) {
        bail!(
            "--perturb-us {}: expected 0..=200 µs (σ of the pushes; 0 records undisturbed demonstrations)",
            a.perturb_us
        );
    }
    if !(0.0..=50.0).contains(&a.miss_grasp) {
        bail!(
            "--miss-grasp {}: expected 0..=50 mm (how far beyond the object's edge the first grasp comes down; 0 grasps at once)",
            a.miss_grasp
        );
    }
    if a.low_approach != 0.0 && !(20.0..=80.0).contains(&a.low_approach) {
        bail!(
            "--low-approach {}: expected 0 (T1's grasp straight down from the 85 mm travel height) or 20..=80 mm (the height it comes in at: clear of the plate's 18 mm rim, below the travel height)",
            a.low_approach
        );
    }
    if let Some(s) = a.scene_seconds {
        if !(0.1..=10.0).contains(&s) {
            bail!(
                "--scene-seconds {s}: expected 0.1..=10 s (how long each scene's episode runs before it stops, unmarked)"
            );
        }
        if let Some(b) = &a.takeover {
            bail!(
                "--scene-seconds with --takeover {}: a scene stops before the policy's first burst; record scenes without a takeover",
                b.display()
            );
        }
    }
    if a.miss_grasp > 0.0
        && let Some(b) = &a.takeover
    {
        bail!(
            "--miss-grasp with --takeover {}: the policy's bursts would drive the arm through the demonstrator's miss; record the misses and the takeovers as two datasets",
            b.display()
        );
    }
    if a.takeover.is_none() {
        for (flag, given) in [
            ("--takeover-gripper", a.takeover_gripper),
            ("--takeover-gap", a.takeover_gap.is_some()),
            ("--takeover-burst", a.takeover_burst.is_some()),
            ("--takeover-until-close", a.takeover_until_close),
            ("--takeover-until-stuck", a.takeover_until_stuck.is_some()),
        ] {
            if given {
                bail!("{flag}: name the bundle that takes over with --takeover BUNDLE");
            }
        }
    }
    for (once, given, until) in [
        (
            "--takeover-until-close",
            a.takeover_until_close,
            "its first close",
        ),
        (
            "--takeover-until-stuck",
            a.takeover_until_stuck.is_some(),
            "it gets stuck",
        ),
    ] {
        if !given {
            continue;
        }
        for (flag, given) in [
            ("--takeover-gap", a.takeover_gap.is_some()),
            ("--takeover-burst", a.takeover_burst.is_some()),
            ("--takeover-gripper", a.takeover_gripper),
        ] {
            if given {
                bail!(
                    "{flag} with {once}: the policy drives from the start (the gripper too) until {until}, so there are no gaps or bursts to set"
                );
            }
        }
    }
    if a.takeover_until_close && a.takeover_until_stuck.is_some() {
        bail!(
            "--takeover-until-close with --takeover-until-stuck: choose one (both hand the arm over once)"
        );
    }
    let defaults = TakeoverTiming::default();
    let timing = TakeoverTiming {
        gap_s: a.takeover_gap.unwrap_or(defaults.gap_s),
        burst_s: a.takeover_burst.unwrap_or(defaults.burst_s),
    };
    if let Err(e) = timing.check() {
        bail!("--takeover-{e}");
    }
    let how = TakeoverHow {
        gripper: a.takeover_gripper,
        timing,
        until_close: a.takeover_until_close,
        until_stuck_s: a.takeover_until_stuck,
    };
    if let (Some(_), Err(e)) = (a.takeover_until_stuck, how.check()) {
        bail!("--takeover-until-stuck: {e}");
    }
    if let Some(dir) = &a.takeover {
        // Refused here, naming the bundle, rather than in the first episode's worker.
        let board = sim_board_config()?;
        armpilot::pipeline::prepare(&board, dir, armpilot::pipeline::Origin::CommandLine)
            .with_context(|| {
                format!(
                    "--takeover {}: the bundle cannot drive the simulated board",
                    dir.display()
                )
            })?;
    }
    let free = dataset::free_bytes(&a.out)
        .with_context(|| format!("--out {}: cannot tell the free space", a.out.display()))?;
    if free < a.min_free_mib.saturating_mul(1 << 20) {
        bail!(
            "--out {}: only {} MiB free on its disk, --min-free-mib is {}: free some space or record elsewhere",
            a.out.display(),
            free >> 20,
            a.min_free_mib
        );
    }
    let board = sim_board_config()?;
    let sha = hex::encode(sha2::Sha256::digest(SIM_TOML.as_bytes()));
    let names: Vec<&str> = Task::ALL.iter().map(|t| t.name()).collect();
    // The crop is the stored pictures' alone: the board the episodes run on (and any
    // takeover bundle's pipeline) keeps its own.
    let mut stored = board.clone();
    stored.camera.crop = a.crop.or(board.camera.crop);
    let meta = dataset_meta(&stored, &names, armpilot::eval::episode::DEMO_HZ, sha);
    let ds = Dataset::create_or_append(&a.out, meta)?;
    let before = ds.episodes()?.len();
    let threads = a
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let total = tasks.len() * a.episodes;
    let wall = Instant::now();
    let tally = Mutex::new((vec![0usize; 5], 0u64));
    let progress = |m: &EpisodeMeta, done: usize| {
        let mut t = tally.lock().unwrap_or_else(|e| e.into_inner());
        t.0[m.task as usize - 1] += 1;
        t.1 += u64::from(m.steps);
        let per: Vec<String> = tasks
            .iter()
            .map(|k| format!("T{} {}", k.number(), t.0[k.index()]))
            .collect();
        let el = wall.elapsed().as_secs_f64();
        let line = format!(
            "{done}/{total} episodes  {}  {} frames  {:.0} s, ETA {:.0} s",
            per.join("  "),
            t.1,
            el,
            el / done as f64 * (total - done) as f64
        );
        super::progress::show(done, total, &line);
    };
    let plan = sim::SimPlan {
        tasks: &tasks,
        episodes: a.episodes,
        seed: a.seed,
        threads,
        perturb_us: a.perturb_us,
        miss_grasp_mm: a.miss_grasp,
        low_approach_mm: a.low_approach,
        takeover: a.takeover.as_deref(),
        takeover_how: how,
        crop: stored.camera.crop,
        scene_s: a.scene_seconds,
    };
    let eps = sim::record_all(&board, &ds, &plan, &progress)?;
    let took = wall.elapsed().as_secs_f64();
    let frames: u64 = eps.iter().map(|m| u64::from(m.steps)).sum();
    let bytes: u64 = eps
        .iter()
        .map(|m| dir_bytes(&ds.episode_dir(m.index)))
        .sum();
    let ok = eps
        .iter()
        .filter(|m| m.outcome == dataset::Outcome::Success)
        .count();
    println!(
        "recorded {} episodes ({ok} marked success) into {} ({} before) in {took:.1} s wall on {threads} thread(s): {:.0} episodes/min",
        eps.len(),
        a.out.display(),
        before,
        eps.len() as f64 / took * 60.0
    );
    println!(
        "{frames} frames, {:.1} MB: {:.0} KB per episode, {:.0} bytes per frame",
        bytes as f64 / 1e6,
        bytes as f64 / 1e3 / eps.len().max(1) as f64,
        bytes as f64 / frames.max(1) as f64
    );
    Ok(())
}

fn dir_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .filter_map(|e| e.metadata().ok())
                .map(|m| m.len())
                .sum()
        })
        .unwrap_or(0)
}
