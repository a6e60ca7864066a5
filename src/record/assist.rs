//! `armpilot record --assist BUNDLE`: the trained policy drives, the operator corrects.
//!
//! # Operator's manual
//! A network trained on demonstrations goes wrong in places the demonstrations never
//! showed; the way to teach it those is to let it drive and correct it where it errs
//! (HG-DAgger, Kelly et al. 2019; `record --sim --takeover` does the same in the
//! simulator, and docs/results.md measures what it gave there). With `--assist BUNDLE`,
//! every episode starts with the bundle's policy driving the arm, as `armpilot run`
//! would: the same preprocessing, encoder, controller, bias and safety limits, at the
//! bundle's rate, on the camera's frames. Touch the stick (or a motion key) and the arm is
//! yours at once, from where it is — the teleoperation starts from the pose the policy
//! left. Let go for [`HAND_BACK_AFTER`] and the policy drives again (its LSTM has seen
//! the whole episode, yours included). The gripper follows whoever drives.
//!
//! Steps the policy drove are flagged [`crate::dataset::flags::PERTURBED`] (the dataset's
//! `source` is `teleop-assist`): a trainer uses their pictures and poses as inputs and
//! learns only your corrections as targets, exactly as with the simulator's takeovers. An
//! episode is started, ended, marked and discarded as in a plain recording; between
//! episodes the arm is yours.
//!
//! The policy only acts on a fresh frame no older than the board's `camera.max_age_ms`;
//! when the camera stalls it holds its last command (the arm stays), as `armpilot run`.

use crate::board::BoardConfig;
use crate::camera::FrameBuf;
use crate::model::manifest::MAX_JOINTS;
use crate::pipeline::{self, Origin, Pipeline, PrepareError, TickError};
use std::path::Path;
use std::time::Duration;
use thiserror::Error;

/// The operator's input has been still this long → the policy drives again.
pub const HAND_BACK_AFTER: Duration = Duration::from_secs(1);

/// Why a bundle cannot assist this recording.
#[derive(Debug, Error)]
pub enum AssistError {
    /// The bundle cannot be made ready for this board.
    #[error("--assist {path}: {source}")]
    Prepare {
        /// The bundle directory.
        path: String,
        /// Which check refused it.
        #[source]
        source: Box<PrepareError>,
    },
    /// The bundle's tasks are not the dataset's, in the same order.
    #[error(
        "--assist {path}: the bundle's tasks are {bundle:?} but the dataset records {dataset:?}: \
         record with --tasks in the bundle's order (or into a dataset of its tasks)"
    )]
    Tasks {
        /// The bundle directory.
        path: String,
        /// The manifest's `tasks`.
        bundle: Vec<String>,
        /// The dataset's task names.
        dataset: Vec<String>,
    },
}

/// Who drives the arm during an assisted episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Driver {
    /// The bundle's policy.
    Policy,
    /// The person teleoperating.
    Operator,
}

/// A bundle's policy driving recorded episodes, until the operator takes over.
#[derive(Debug)]
pub struct Assist {
    pipe: Pipeline,
    period: Duration,
    max_age: Duration,
    next_tick: Duration,
    /// The policy's last command, pulses in the board's joint order.
    desired: [f32; MAX_JOINTS],
    /// `desired` holds a command of this episode.
    ready: bool,
    driver: Driver,
    /// When the operator last moved the arm.
    last_moved: Duration,
}

impl Assist {
    /// The bundle at `dir` made ready for `board`, held to every check `armpilot run`
    /// makes (files, golden vectors, fit to the board; no signature: the operator named
    /// it), for a dataset of `tasks` (the bundle's one-hot order must be theirs).
    pub fn new(board: &BoardConfig, dir: &Path, tasks: &[String]) -> Result<Assist, AssistError> {
        let path = dir.display().to_string();
        let pipe = pipeline::prepare(board, dir, Origin::CommandLine).map_err(|source| {
            AssistError::Prepare {
                path: path.clone(),
                source: Box::new(source),
            }
        })?;
        let bundle = &pipe.policy().bundle().manifest().tasks;
        if bundle.as_slice() != tasks {
            return Err(AssistError::Tasks {
                path,
                bundle: bundle.clone(),
                dataset: tasks.to_vec(),
            });
        }
        Ok(Assist {
            period: pipe.settings().period,
            max_age: pipe.settings().max_frame_age,
            pipe,
            next_tick: Duration::ZERO,
            desired: [0.0; MAX_JOINTS],
            ready: false,
            driver: Driver::Policy,
            last_moved: Duration::ZERO,
        })
    }

    /// The bundle.
    pub fn pipeline(&self) -> &Pipeline {
        &self.pipe
    }

    /// Who drives now.
    pub fn driver(&self) -> Driver {
        self.driver
    }

    /// An episode of `task` (1-based) starts at `now`: the policy's state cleared, the
    /// policy driving.
    pub fn begin(&mut self, task: u8, now: Duration) -> Result<(), TickError> {
        self.pipe.reset(usize::from(task.saturating_sub(1)))?;
        self.next_tick = now;
        self.ready = false;
        self.driver = Driver::Policy;
        Ok(())
    }

    /// One recorder tick at `now`: `frame` is the camera's newest (`fresh` when it arrived
    /// this tick), `commanded` the pulses last commanded (board order), `moves` whether
    /// the operator is moving the arm. The policy ticks when due (whoever drives); the
    /// driver changes hands. Returns the policy's command and the time to reach it when
    /// the policy drives, `None` when the operator does (or the policy has no command yet).
    pub fn step(
        &mut self,
        now: Duration,
        frame: &FrameBuf,
        fresh: bool,
        commanded: &[u16],
        moves: bool,
    ) -> Result<Option<(&[f32], Duration)>, TickError> {
        let usable = fresh && frame.meta.is_some_and(|m| m.age <= self.max_age);
        if now >= self.next_tick && usable {
            self.pipe.command(frame, commanded, &mut self.desired)?;
            self.ready = true;
            self.next_tick += self.period;
            while self.next_tick <= now {
                self.next_tick += self.period;
            }
        }
        if moves {
            self.driver = Driver::Operator;
            self.last_moved = now;
        } else if self.driver == Driver::Operator
            && now.saturating_sub(self.last_moved) >= HAND_BACK_AFTER
        {
            self.driver = Driver::Policy;
        }
        if self.driver == Driver::Operator || !self.ready {
            return Ok(None);
        }
        // Reach the command by the policy's next tick, as the runtime's moves do.
        let period = self
            .next_tick
            .saturating_sub(now)
            .max(Duration::from_millis(10));
        let n = commanded.len().min(MAX_JOINTS);
        Ok(Some((&self.desired[..n], period)))
    }
}
