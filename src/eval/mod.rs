//! `armpilot eval`: the paper's protocol on the simulated board.
//!
//! Episodes of the chosen tasks, each a new seeded trial (a new random pose of the
//! objects), each with the task's time limit, judged by the task's test
//! (`sim::task`), run closed loop through the real loop ([`episode`]). Episodes run in
//! parallel on all cores; every episode's result depends on its task and seed only, so the
//! summary is the same for any thread count. [`Summary`] gives per task the successes, a
//! 95 % Wilson score interval and the median time to success.

pub mod episode;

pub use episode::{Outcome, Policy};

use crate::board::BoardConfig;
use crate::sim::task::Task;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use thiserror::Error;

/// Why an episode could not run (a policy that fails is an outcome, not an error).
#[derive(Debug, Error)]
pub enum EvalError {
    /// The bundle cannot be made ready for the simulated board.
    #[error(transparent)]
    Prepare(#[from] crate::pipeline::PrepareError),
    /// The runtime failed (not a task failure: the loop itself).
    #[error(transparent)]
    Runtime(#[from] crate::runtime::RuntimeError),
    /// The emulated servo controller failed.
    #[error(transparent)]
    Servo(#[from] crate::servo::ServoError),
    /// The simulated camera cannot be built.
    #[error(transparent)]
    Camera(#[from] crate::camera::CameraError),
    /// The scripted buttons cannot be built.
    #[error(transparent)]
    Buttons(#[from] crate::buttons::ButtonError),
}

/// The seed of episode `k` of `task` in an evaluation seeded `seed`.
pub fn episode_seed(seed: u64, task: Task, k: usize) -> u64 {
    seed.wrapping_mul(1_000_003)
        .wrapping_add((task.number() as u64) << 32)
        .wrapping_add(k as u64)
}

/// Run `episodes` episodes of each of `tasks` on `threads` threads; `progress` is called
/// (from any thread) after each episode with the outcome and how many are done.
// The command line's options, one to one: a struct would only rename them.
#[allow(clippy::too_many_arguments)]
pub fn run_all(
    board: &BoardConfig,
    tasks: &[Task],
    episodes: usize,
    seed: u64,
    policy: Policy,
    rate_hz: Option<f32>,
    threads: usize,
    progress: &(dyn Fn(&Outcome, usize) + Sync),
) -> Result<Vec<Outcome>, EvalError> {
    let jobs: Vec<(Task, u64)> = tasks
        .iter()
        .flat_map(|t| (0..episodes).map(move |k| (*t, episode_seed(seed, *t, k))))
        .collect();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<Outcome, EvalError>>>> =
        Mutex::new((0..jobs.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..threads.max(1).min(jobs.len().max(1)) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(&(task, seed)) = jobs.get(i) else {
                        return;
                    };
                    let r = episode::run(board, task, seed, policy, rate_hz, None);
                    if let Ok(o) = &r {
                        progress(o, done.fetch_add(1, Ordering::SeqCst) + 1);
                    }
                    results.lock().unwrap_or_else(|e| e.into_inner())[i] = Some(r);
                }
            });
        }
    });
    let results = results.into_inner().unwrap_or_else(|e| e.into_inner());
    results
        .into_iter()
        .map(|r| r.expect("every job ran"))
        .collect()
}

/// One task's row of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// The task.
    pub task: Task,
    /// Episodes run.
    pub episodes: usize,
    /// Episodes that succeeded.
    pub successes: usize,
    /// 95 % Wilson score interval of the success rate.
    pub wilson95: (f64, f64),
    /// Median simulated time to success, s (`None` without successes).
    pub median_time_s: Option<f32>,
}

/// The 95 % Wilson score interval for `k` successes in `n` trials.
pub fn wilson(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (z, n, p) = (1.959_964, n as f64, k as f64 / n as f64);
    let d = 1.0 + z * z / n;
    let c = (p + z * z / (2.0 * n)) / d;
    let h = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / d;
    ((c - h).max(0.0), (c + h).min(1.0))
}

/// Per task (in the order of `tasks`), the summary of `outcomes`.
pub fn summarize(tasks: &[Task], outcomes: &[Outcome]) -> Vec<Summary> {
    tasks
        .iter()
        .map(|t| {
            let mine: Vec<&Outcome> = outcomes.iter().filter(|o| o.task == *t).collect();
            let successes = mine.iter().filter(|o| o.success).count();
            let mut times: Vec<f32> = mine.iter().filter_map(|o| o.time_to_success).collect();
            times.sort_by(f32::total_cmp);
            let median_time_s = (!times.is_empty()).then(|| {
                let n = times.len();
                if n % 2 == 1 {
                    times[n / 2]
                } else {
                    (times[n / 2 - 1] + times[n / 2]) / 2.0
                }
            });
            Summary {
                task: *t,
                episodes: mine.len(),
                successes,
                wilson95: wilson(successes, mine.len()),
                median_time_s,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests;
