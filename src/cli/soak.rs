//! `armpilot bench --soak TICKS`: the whole runtime on the simulated board for TICKS
//! ticks of the stepped clock, with faults injected, resident memory sampled and the
//! safety limits checked after every tick.
//!
//! Injected, on a fixed schedule: a camera stall of 40 ticks every 5,000 ticks, a servo
//! link drop of 20 ticks every 7,000 ticks, a live reload (SIGHUP's path: the store's
//! `current`, prepared on the housekeeping thread and swapped in at a tick boundary)
//! every 20,000 ticks; a task is pressed every 50 simulated seconds (tasks in turn; the
//! task time limit ends each). Reported: resident memory (`/proc/self/statm`) at 20
//! points, its growth after warm-up (first 2 % of the ticks), safety violations
//! (commands outside a joint's limits or moving faster than `max_speed_us_per_s`), the counters.
//!
//! Resident memory swings by ~20 MiB around each reload (two pipelines are alive while
//! the new one is prepared), so a sample's value depends on where it falls in the reload
//! cycle. The growth figure that tells a leak from that swing is the *settled* one: the
//! memory sampled at the same phase of every cycle, the tick before each reload is asked
//! (10,000 ticks after the previous one), first against last.

use crate::cli::model::default_bundle_dir;
use anyhow::{Context, Result, bail};
use armpilot::buttons::{ButtonEvent, TaskButtons};
use armpilot::pipeline::{self, Origin};
use armpilot::runtime::reload::{ReloadOptions, Reloader};
use armpilot::runtime::simboard::{open_sim, sim_board_config};
use armpilot::runtime::{Runtime, TickOutcome};
use armpilot::store::{InstallOptions, Source, Store};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// A press of the next task every `period` of the loop's clock.
struct Periodic {
    period: Duration,
    next: Duration,
    task: u8,
    tasks: u8,
}

impl TaskButtons for Periodic {
    fn poll(&mut self, now: Duration) -> Option<ButtonEvent> {
        if now < self.next {
            return None;
        }
        self.next += self.period;
        let k = self.task;
        self.task = (self.task + 1) % self.tasks;
        Some(ButtonEvent::Task(k))
    }
}

/// The soak's own store, removed at the end.
struct TempStore(std::path::PathBuf);
impl Drop for TempStore {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Resident set size in bytes.
fn rss_bytes() -> u64 {
    let page = 4096;
    std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1)?.parse::<u64>().ok())
        .map_or(0, |p| p * page)
}

pub fn soak(ticks: u64) -> Result<()> {
    if !(1_000..=100_000_000).contains(&ticks) {
        bail!("--soak {ticks}: expected 1000..=100000000 ticks");
    }
    let board = sim_board_config()?;
    let tmp = TempStore(std::env::temp_dir().join(format!("armpilot-soak-{}", std::process::id())));
    let store = Store::create(&tmp.0)?;
    let mut board = board;
    board.store.root = store.root().to_path_buf();
    let opts = InstallOptions::new(board.clone(), "board/sim.toml (embedded)");
    store
        .install(Source::Dir(default_bundle_dir()), &opts)
        .context("installing the packaged bundle into the soak's store")?;
    let current = store.current().context("the store has a current bundle")?;
    let pipe = pipeline::prepare(&board, &current, Origin::Store)?;
    let tasks = pipe.policy().bundle().manifest().tasks.len() as u8;
    let settings = pipe.settings().clone();
    let (mut dev, sim) = open_sim(&board, &[], false)?;
    dev.buttons = Box::new(Periodic {
        period: Duration::from_secs(50),
        next: Duration::from_secs(1),
        task: 0,
        tasks,
    });
    let clock = dev.clock.clone();
    let mut rt = Runtime::new(board.clone(), pipe, dev)?;
    rt.start()?;
    let hup = Arc::new(AtomicBool::new(false));
    let reloader = Reloader::spawn(
        board.clone(),
        settings,
        store.root().to_path_buf(),
        rt.pipeline(),
        hup.clone(),
        Duration::from_millis(20),
        ReloadOptions::default(),
    );
    rt.set_reloader(reloader);

    let limits: Vec<(u16, u16)> = board
        .arm
        .joints
        .iter()
        .map(|j| (j.min_us, j.max_us))
        .collect();
    // The top speed over one tick (the safety stage's rule, written again: the soak checks it).
    let max_step = (f64::from(board.arm.max_speed_us_per_s) * rt.settings().period.as_secs_f64())
        .round()
        .max(1.0) as i32;
    let mut last: Vec<u16> = rt.devices().arm.last_commanded().to_vec();
    let (mut violations, mut reloads_asked) = (0u64, 0u64);
    let warm = (ticks / 50).max(1);
    let sample_every = (ticks / 20).max(1);
    let mut rss_warm = 0u64;
    let mut rss_max = 0u64;
    let mut settled: Vec<(u64, u64)> = Vec::new();
    let wall = Instant::now();
    println!(
        "soak: {ticks} ticks at {:.0} Hz on the simulated board",
        1.0 / rt.settings().period.as_secs_f64()
    );
    println!(
        "{:>10} {:>10} {:>10} {:>9}",
        "tick", "sim s", "rss MiB", "wall s"
    );
    for i in 0..ticks {
        if i % 5_000 == 2_500 {
            sim.camera.set_stalled(true);
        }
        if i % 5_000 == 2_540 {
            sim.camera.set_stalled(false);
        }
        if i % 7_000 == 3_500 {
            sim.link.set_link_down(true);
        }
        if i % 7_000 == 3_520 {
            sim.link.set_link_down(false);
        }
        if i % 20_000 == 10_000 {
            hup.store(true, Ordering::SeqCst);
            reloads_asked += 1;
        }
        let o = rt.tick()?;
        let now = rt.devices().arm.last_commanded();
        if o == TickOutcome::Commanded {
            for (j, (&p, &(lo, hi))) in now.iter().zip(&limits).enumerate() {
                let step = (i32::from(p) - i32::from(last[j])).abs();
                if !(lo..=hi).contains(&p) || step > max_step {
                    violations += 1;
                }
            }
        }
        last.clear();
        last.extend_from_slice(now);
        clock.sleep_until(rt.next_deadline());
        if i == warm {
            rss_warm = rss_bytes();
        }
        if i % 20_000 == 9_999 && i > warm {
            settled.push((i, rss_bytes()));
        }
        if i % sample_every == 0 || i + 1 == ticks {
            let r = rss_bytes();
            rss_max = rss_max.max(r);
            println!(
                "{i:>10} {:>10.0} {:>10.2} {:>9.1}",
                clock.now().as_secs_f64(),
                r as f64 / (1 << 20) as f64,
                wall.elapsed().as_secs_f64()
            );
        }
    }
    let rss_end = rss_bytes();
    let c = rt.stats().counters;
    rt.stop()?;
    let growth = rss_end as f64 - rss_warm as f64;
    println!(
        "resident memory: {:.2} MiB after warm-up (tick {warm}), {:.2} MiB at the end, max {:.2} MiB: \
         growth {:+.3} MiB (goal < 1 MiB)",
        rss_warm as f64 / 1048576.0,
        rss_end as f64 / 1048576.0,
        rss_max as f64 / 1048576.0,
        growth / 1048576.0
    );
    if let (Some(&(t0, r0)), Some(&(t1, r1))) = (settled.first(), settled.last()) {
        let mib = |r: u64| r as f64 / 1048576.0;
        let lo = settled.iter().map(|s| s.1).min().unwrap_or(r0);
        let hi = settled.iter().map(|s| s.1).max().unwrap_or(r0);
        println!(
            "settled (the tick before each reload, {} samples): {:.2} MiB at tick {t0}, {:.2} MiB \
             at tick {t1}, range {:.2}–{:.2} MiB: growth {:+.3} MiB (goal < 1 MiB)",
            settled.len(),
            mib(r0),
            mib(r1),
            mib(lo),
            mib(hi),
            (r1 as f64 - r0 as f64) / 1048576.0
        );
        let curve: Vec<String> = settled.iter().map(|s| format!("{:.1}", mib(s.1))).collect();
        println!("settled curve, MiB: {}", curve.join(" "));
    }
    println!(
        "safety violations: {violations} (goal 0); ticks {}, commands {}, stale {}, link faults {}, \
         reloads {} of {reloads_asked} asked, reload failures {}, overruns {}",
        c.ticks, c.commands, c.stale, c.link_faults, c.reloads, c.reload_failures, c.overruns
    );
    println!("{:.1} s wall", wall.elapsed().as_secs_f64());
    if violations > 0 {
        bail!("{violations} safety violations");
    }
    Ok(())
}
