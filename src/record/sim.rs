//! `armpilot record --sim`: the scripted demonstrators, recorded.
//!
//! Each episode is a seeded trial of a task ([`crate::eval::episode_seed`], the same
//! seeds `eval` uses for the same `--seed`: record with one seed, evaluate with another).
//! The demonstrator drives the arm at 30 Hz through the safety stage and the SSC-32U
//! protocol into the emulator; at every tick the simulated camera's frame (taken before
//! the command, as the robot's loop sees it) is preprocessed and stored with the
//! commanded pulses. The episode ends as `eval` ends it (the task's test held for
//! [`crate::eval::episode::SETTLE`], or the time limit) and is marked with the judge's
//! outcome, and its `episode.json` says where the trial's objects and tape marks stood at
//! the start (`objects`). With [`SimPlan::scene_s`] each episode stops after its first
//! seconds instead, unmarked: a scene, for an encoder's training. Episode `k` of the plan gets number `first + k` whatever the
//! thread count, so a dataset recorded from a seed is the same on any machine.

use super::{RecordError, image_spec};
use crate::board::BoardConfig;
use crate::dataset::{Dataset, EpisodeMeta, ObjectPlace, Outcome, Step, flags};
use crate::eval::episode::TakeoverHow;
use crate::eval::{Episode, Policy, episode_seed};
use crate::model::image::Preprocessor;
use crate::sim::task::{Mark, Setup, Task};
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// What to record.
#[derive(Debug, Clone, Copy)]
pub struct SimPlan<'a> {
    /// The tasks, in this order.
    pub tasks: &'a [Task],
    /// Episodes per task.
    pub episodes: usize,
    /// The recording's seed.
    pub seed: u64,
    /// Worker threads (the dataset does not depend on it).
    pub threads: usize,
    /// σ of the demonstrator's disturbances, µs ([`crate::eval::Perturbation`]; 0: none).
    /// Disturbed steps are flagged [`crate::dataset::flags::PERTURBED`].
    pub perturb_us: f32,
    /// The first grasp of each episode (T1, T5) missed on purpose, this many mm beyond the
    /// object's edge, then
    /// grasped again ([`crate::eval::Episode::miss_first_grasp`]; 0: never). The miss's
    /// steps are flagged [`crate::dataset::flags::PERTURBED`], the way back is the lesson.
    pub miss_grasp_mm: f32,
    /// T1's grasps come in low, at this height above the table, mm
    /// ([`crate::eval::Episode::approach_low`]; 0: from the travel height). Only T1's
    /// episodes change (T5's block stands 28 mm tall beside its towel) and say `-low` in
    /// their source.
    pub low_approach_mm: f32,
    /// A bundle that takes the arm over in bursts ([`crate::eval::episode::Takeover`]);
    /// its steps are flagged [`crate::dataset::flags::PERTURBED`] too.
    pub takeover: Option<&'a Path>,
    /// How the takeover runs: the gripper too, and its gaps and bursts.
    pub takeover_how: TakeoverHow,
    /// The stored pictures' crop (fractions of the camera frame; `None`: the board's
    /// `camera.crop`, or the whole frame). The dataset's meta must say the same
    /// ([`crate::record::dataset_meta`] of a board with this crop).
    pub crop: Option<[f32; 4]>,
    /// Stop each episode after its first this many seconds, marked
    /// [`Outcome::Unmarked`] (the judge never saw it end) with `-scene` in its source: many
    /// short episodes are many scenes — the objects' places (`objects`) and the pictures of
    /// them before the arm has moved anything — for training an encoder, not a controller
    /// (the trainer's `--scenes`). `None`: each episode runs to its end.
    pub scene_s: Option<f32>,
}

/// Record one scripted episode of `task` from `seed` as episode `index` of `ds`, taught
/// as `plan` says (its disturbances, miss, low approach and takeover; the pictures cropped
/// to its crop or as the board's camera crops them; its tasks, counts and threads are not
/// read here).
pub fn record_episode(
    board: &BoardConfig,
    ds: &Dataset,
    index: u32,
    (task, seed): (Task, u64),
    plan: &SimPlan,
) -> Result<EpisodeMeta, RecordError> {
    let (perturb_us, takeover) = (plan.perturb_us, plan.takeover);
    let mut ep = Episode::new(board, task, seed, Policy::Scripted, None, None)?;
    ep.attach_camera()?;
    if perturb_us > 0.0 {
        ep.perturb(perturb_us);
    }
    // only the tasks with a grasp to miss are changed (and say so in their source)
    let miss_mm = if matches!(task, Task::PickPlace | Task::TowelRub) {
        plan.miss_grasp_mm
    } else {
        0.0
    };
    if miss_mm > 0.0 {
        ep.miss_first_grasp(miss_mm);
    }
    let low_mm = if task == Task::PickPlace {
        plan.low_approach_mm
    } else {
        0.0
    };
    if low_mm > 0.0 {
        ep.approach_low(low_mm);
    }
    if let Some(dir) = takeover {
        ep.take_over(dir, plan.takeover_how)?;
    }
    let mut source = String::from("sim-scripted");
    for (on, label) in [
        (perturb_us > 0.0, "-perturbed"),
        (miss_mm > 0.0, "-missed"),
        (low_mm > 0.0, "-low"),
        (takeover.is_some(), "-takeover"),
        (plan.scene_s.is_some(), "-scene"),
    ] {
        if on {
            source.push_str(label);
        }
    }
    let mut spec = image_spec(board);
    spec.crop = plan.crop.unwrap_or(spec.crop);
    let mut pre = Preprocessor::new(&spec, None, board.camera.width, board.camera.height)?;
    let mut rgb = vec![0u8; pre.output_len()];
    let mut w = ds.begin(index, task.number() as u8, &source, Some(seed))?;
    w.set_objects(places(ep.setup()));
    loop {
        let t = ep.elapsed();
        let s = ep.step()?;
        if s.commanded
            && let Some(frame) = ep.frame()
        {
            pre.run_rgb(frame, &mut rgb)?;
            w.push(&Step {
                t,
                pulses: ep.commanded(),
                rgb: &rgb,
                flags: if ep.last_perturbed() {
                    flags::PERTURBED
                } else {
                    0
                },
            })?;
        }
        if let Some(cut) = plan.scene_s
            && ep.elapsed().as_secs_f32() >= cut
        {
            return Ok(w.finish(Outcome::Unmarked)?);
        }
        if let Some(o) = s.done {
            let outcome = if o.success {
                Outcome::Success
            } else {
                Outcome::Failure
            };
            return Ok(w.finish(outcome)?);
        }
    }
}

/// Where the trial's objects stand at its start, then its tape marks (the targets), as
/// `episode.json` says it.
fn places(setup: &Setup) -> Vec<ObjectPlace> {
    let place = |kind: &str, at_mm, yaw: f32| ObjectPlace {
        kind: kind.into(),
        at_mm,
        yaw_deg: yaw.to_degrees(),
    };
    let objects = setup
        .objects
        .iter()
        .map(|o| place(o.kind.name(), o.at, o.yaw));
    let marks = setup.marks.iter().map(|m| match *m {
        Mark::Circle { at, .. } => place("tape-circle", at, 0.0),
        Mark::Rect { at, yaw, .. } => place("tape-rect", at, yaw),
    });
    objects.chain(marks).collect()
}

/// Record `plan` into `ds`, numbering from the dataset's next episode; `progress` is
/// called (from any thread) after each episode with it and how many are done. The first
/// error stops the recording (episodes already finished stay).
pub fn record_all(
    board: &BoardConfig,
    ds: &Dataset,
    plan: &SimPlan,
    progress: &(dyn Fn(&EpisodeMeta, usize) + Sync),
) -> Result<Vec<EpisodeMeta>, RecordError> {
    let first = ds.next_index()?;
    let jobs: Vec<(Task, u64)> = plan
        .tasks
        .iter()
        .flat_map(|t| (0..plan.episodes).map(move |k| (*t, episode_seed(plan.seed, *t, k))))
        .collect();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let results: Mutex<Vec<Option<Result<EpisodeMeta, RecordError>>>> =
        Mutex::new((0..jobs.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..plan.threads.max(1).min(jobs.len().max(1)) {
            s.spawn(|| {
                while !failed.load(Ordering::SeqCst) {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(&(task, seed)) = jobs.get(i) else {
                        return;
                    };
                    let r = record_episode(board, ds, first + i as u32, (task, seed), plan);
                    match &r {
                        Ok(m) => progress(m, done.fetch_add(1, Ordering::SeqCst) + 1),
                        Err(_) => failed.store(true, Ordering::SeqCst),
                    }
                    results.lock().unwrap_or_else(|e| e.into_inner())[i] = Some(r);
                }
            });
        }
    });
    let results = results.into_inner().unwrap_or_else(|e| e.into_inner());
    results.into_iter().flatten().collect()
}
