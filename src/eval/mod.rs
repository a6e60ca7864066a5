//! `armpilot eval`: the paper's protocol on the simulated board.
//!
//! Episodes of the chosen tasks, each a new seeded trial (a new random pose of the
//! objects), each with the task's time limit, judged by the task's test
//! (`sim::task`), run closed loop through the real loop ([`episode`]). Episodes run in
//! parallel on all cores; every episode's result depends on its task and seed only, so the
//! summary is the same for any thread count. [`Summary`] gives per task the successes, a
//! 95 % Wilson score interval, the median time to success and the failures counted by the
//! furthest milestone they reached ([`Outcome::reached`], from the task's judge), with how
//! long they then sat there before the time limit ([`Outcome::reached_at`]): stuck early,
//! or still on the way.
//!
//! An [`Episode`] can also be stepped by hand, one physics step at a time (`armpilot sim`
//! shows one that way, `armpilot bench --sim` times one); [`gif`] draws one as an animated
//! picture ([`run_one`] with a directory, `armpilot eval --gif`).

pub mod episode;
pub mod gif;

pub use episode::{Episode, Outcome, Perturbation, Policy, StepTimes, Stepped};

use crate::board::BoardConfig;
use crate::sim::task::Task;
use std::path::Path;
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
    /// A policy taking over a scripted episode ([`episode::Takeover`]) failed to decide.
    #[error("the policy taking over: {0}")]
    Policy(#[from] crate::policy::PolicyError),
    /// A camera frame could not be made the network's input.
    #[error(transparent)]
    Image(#[from] crate::model::image::ImageError),
    /// The takeover cannot run as asked: its gaps or bursts cannot be drawn from
    /// ([`episode::TakeoverTiming`]), or the board lacks what it needs.
    #[error("takeover: {0}")]
    Takeover(String),
    /// An episode's picture (`--gif`) cannot be written.
    #[error("episode picture {path}: {source} (is the --gif directory writable, with space left?)")]
    Gif {
        /// The picture's file.
        path: std::path::PathBuf,
        /// What failed.
        #[source]
        source: image::ImageError,
    },
}

/// The seed of episode `k` of `task` in an evaluation seeded `seed`.
pub fn episode_seed(seed: u64, task: Task, k: usize) -> u64 {
    seed.wrapping_mul(1_000_003)
        .wrapping_add((task.number() as u64) << 32)
        .wrapping_add(k as u64)
}

/// What [`run_all`] runs.
#[derive(Debug, Clone, Copy)]
pub struct Plan<'a> {
    /// The tasks, in this order.
    pub tasks: &'a [Task],
    /// Episodes per task.
    pub episodes: usize,
    /// The evaluation's seed ([`episode_seed`] gives each episode's).
    pub seed: u64,
    /// Who controls the arm.
    pub policy: Policy<'a>,
    /// A bundle's control rate, overriding the bundle's.
    pub rate_hz: Option<f32>,
    /// Worker threads (the result does not depend on it).
    pub threads: usize,
    /// Write an animated picture of every episode into this directory ([`gif`]).
    pub gif: Option<&'a Path>,
}

/// One episode, with its picture when `gif` names a directory.
pub fn run_one(
    board: &BoardConfig,
    task: Task,
    seed: u64,
    policy: Policy,
    rate_hz: Option<f32>,
    gif: Option<&Path>,
) -> Result<Outcome, EvalError> {
    let Some(dir) = gif else {
        return episode::run(board, task, seed, policy, rate_hz, None);
    };
    let setup = crate::sim::task::Setup::new(task, seed);
    let mut scene = crate::sim::scene::Scene::default();
    scene.objects.clear();
    scene.marks = setup.marks;
    let mut pic = gif::EpisodeGif::new(dir, task, seed, scene)?;
    let mut hook = |t: std::time::Duration, arm: &_, objects: &[_]| pic.frame(t, arm, objects);
    let o = episode::run(
        board,
        task,
        seed,
        policy,
        rate_hz,
        Some((gif::EpisodeGif::every(), &mut hook)),
    )?;
    pic.finish(&o)?;
    Ok(o)
}

/// Run `plan.episodes` episodes of each of `plan.tasks`; `progress` is called (from any
/// thread) after each episode with the outcome and how many are done.
pub fn run_all(
    board: &BoardConfig,
    plan: &Plan,
    progress: &(dyn Fn(&Outcome, usize) + Sync),
) -> Result<Vec<Outcome>, EvalError> {
    let Plan {
        tasks,
        episodes,
        seed,
        policy,
        rate_hz,
        threads,
        gif,
    } = *plan;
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
                    let r = run_one(board, task, seed, policy, rate_hz, gif);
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
    /// The failures counted by the furthest milestone each reached (one count per
    /// [`Task::milestones`] entry).
    pub failures_by_milestone: Vec<usize>,
    /// Over the failures: the median of the gripper's closest low approach to the task's
    /// object ([`Approach::low_mm`](crate::sim::task::Approach)), mm, and how many came low.
    pub failures_low: (Option<f32>, usize),
    /// Over the failures: the median distance of the closest grasp tried
    /// ([`Approach::closed_mm`](crate::sim::task::Approach)), mm, and how many tried one.
    pub failures_closed: (Option<f32>, usize),
    /// Over the failures that tried a grasp: the median size of its offset from the
    /// object along the reach and across it, mm (`Approach::closed_offset_mm`), and how
    /// many were beyond the object (further from the base) and how many turned past it.
    pub failures_closed_offset: ([Option<f32>; 2], [usize; 2]),
    /// The median speed of the point between the fingertips at the grasp tried, mm/s:
    /// over the failures, and over the successes.
    pub closed_speed_mm_s: [Option<f32>; 2],
    /// Over the failures that reached some milestone: the median time from first reaching
    /// their furthest to the end of the trial, s, and how many. Near zero: still on the way
    /// when the time ran out; near the whole limit: stuck early.
    pub failures_stuck_s: (Option<f32>, usize),
}

/// The median of `v` (sorted here), and how many there are.
fn median(mut v: Vec<f32>) -> (Option<f32>, usize) {
    v.sort_by(f32::total_cmp);
    let n = v.len();
    let m = (n > 0).then(|| {
        if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        }
    });
    (m, n)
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
            let (median_time_s, _) =
                median(mine.iter().filter_map(|o| o.time_to_success).collect());
            let failed = || mine.iter().filter(|o| !o.success);
            let offsets = || failed().filter_map(|o| o.approach.closed_offset_mm);
            let mut failures_by_milestone = vec![0; t.milestones().len()];
            for o in failed() {
                let last = failures_by_milestone.len() - 1;
                failures_by_milestone[usize::from(o.reached).min(last)] += 1;
            }
            Summary {
                task: *t,
                episodes: mine.len(),
                failures_by_milestone,
                failures_low: median(failed().filter_map(|o| o.approach.low_mm).collect()),
                failures_closed: median(failed().filter_map(|o| o.approach.closed_mm).collect()),
                failures_closed_offset: (
                    [0, 1].map(|k| median(offsets().map(|v| v[k].abs()).collect()).0),
                    [0, 1].map(|k| offsets().filter(|v| v[k] > 0.0).count()),
                ),
                closed_speed_mm_s: [false, true].map(|ok| {
                    let v = mine.iter().filter(|o| o.success == ok);
                    median(v.filter_map(|o| o.approach.closed_speed_mm_s).collect()).0
                }),
                failures_stuck_s: median(
                    failed()
                        .filter_map(|o| o.reached_at.map(|at| o.seconds - at))
                        .collect(),
                ),
                successes,
                wilson95: wilson(successes, mine.len()),
                median_time_s,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests;
