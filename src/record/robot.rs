//! `armpilot record` on the robot: teleoperation, recorded.
//!
//! Every tick (the camera's rate, ~30 Hz): the buttons and the operator's input are read,
//! the newest camera frame is taken, the teleoperation moves the target pose and the arm
//! is commanded through the safety stage; while an episode is being recorded the frame
//! (taken before the command, as the robot's loop sees it) is preprocessed to the
//! network's view and stored with the pulses the safety stage let through.
//!
//! Controls — buttons: task button k starts an episode of task k (ending one being
//! recorded, kept); stop ends it (kept). Input device ([`crate::teleop::Action`]):
//! start/stop, discard (the episode being recorded, or else the last one), mark success /
//! failure (ends the episode being recorded with that mark, or marks the last one), task
//! k / next task (when idle), home (when idle), quit. The LEDs show the task while
//! recording, idle otherwise. Recording refuses to start, and stops (keeping the
//! episode), when the dataset's disk has less than `min_free` left.
//!
//! With an [`Assist`] ([`Recorder::with_assist`], `--assist BUNDLE`) a trained policy
//! drives each recorded episode until the operator moves, and again once they let go
//! (see [`super::assist`]); the steps it drove are flagged `PERTURBED`.

use super::assist::{Assist, Driver};
use super::{RecordError, image_spec};
use crate::board::BoardConfig;
use crate::buttons::{ButtonEvent, LedState};
use crate::camera::FrameBuf;
use crate::dataset::{Dataset, EpisodeWriter, Outcome, Step, flags, free_bytes};
use crate::model::image::Preprocessor;
use crate::runtime::Devices;
use crate::servo::kinematics::{ArmModel, board_order, home_pulses, names_order};
use crate::teleop::{Action, Teleop, TeleopInput};
use std::time::Duration;

/// What happened in a tick, for the progress line and the caller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    /// Nothing to report.
    None,
    /// An episode started (its number).
    Started(u32),
    /// An episode was kept (its number, steps).
    Kept(u32, u32),
    /// An episode was discarded (its number).
    Discarded(u32),
    /// The last episode was marked.
    Marked(u32, Outcome),
    /// The operator asked to leave.
    Quit,
    /// Too little disk left: recording stopped or refused.
    DiskFull,
}

/// The recorder on the robot's devices (or the simulated board's, for tests).
pub struct Recorder {
    board: BoardConfig,
    dev: Devices,
    input: Box<dyn TeleopInput>,
    ds: Dataset,
    pre: Preprocessor,
    teleop: Teleop,
    frame: FrameBuf,
    rgb: Vec<u8>,
    /// The task chosen (1-based).
    task: u8,
    writer: Option<(EpisodeWriter, Duration)>,
    pending_flags: u8,
    min_free: u64,
    next_disk_check: Duration,
    last_tick: Option<Duration>,
    free: u64,
    /// `--assist`: the policy that drives recorded episodes until the operator takes over.
    assist: Option<Assist>,
    /// The policy commanded the arm this tick (its step is flagged).
    policy_drove: bool,
}

impl Recorder {
    /// Start the devices, home the arm, and be ready to record into `ds` (task 1 chosen).
    pub fn new(
        board: BoardConfig,
        mut dev: Devices,
        input: Box<dyn TeleopInput>,
        ds: Dataset,
        min_free: u64,
    ) -> Result<Recorder, RecordError> {
        let spec = image_spec(&board);
        let pre = Preprocessor::new(&spec, None, board.camera.width, board.camera.height)?;
        dev.camera.start().map_err(RecordError::from)?;
        dev.arm
            .start(dev.clock.as_ref())
            .map_err(RecordError::from)?;
        let home = home_pulses(&board.arm);
        let teleop = Teleop::new(board.teleop.config(), ArmModel::new(&board.arm), home);
        let frame = FrameBuf::with_capacity(dev.camera.max_frame_bytes());
        let rgb = vec![0u8; pre.output_len()];
        Ok(Recorder {
            board,
            dev,
            input,
            ds,
            pre,
            teleop,
            frame,
            rgb,
            task: 1,
            writer: None,
            pending_flags: 0,
            min_free,
            next_disk_check: Duration::ZERO,
            last_tick: None,
            free: u64::MAX,
            assist: None,
            policy_drove: false,
        })
    }

    /// Let `assist`'s policy drive every recorded episode until the operator takes over
    /// (`record --assist`; see [`super::assist`]).
    pub fn with_assist(mut self, assist: Assist) -> Recorder {
        self.assist = Some(assist);
        self
    }

    /// Who drives the arm now: `None` when no assisted episode is being recorded.
    pub fn driver(&self) -> Option<Driver> {
        self.writer.as_ref()?;
        self.assist.as_ref().map(Assist::driver)
    }

    /// The dataset.
    pub fn dataset(&self) -> &Dataset {
        &self.ds
    }
    /// The devices (the clock, the arm).
    pub fn devices(&self) -> &Devices {
        &self.dev
    }
    /// The task chosen (1-based).
    pub fn task(&self) -> u8 {
        self.task
    }
    /// The episode being recorded: its number, steps, bytes, seconds.
    pub fn recording(&self) -> Option<(u32, u32, u64, f32)> {
        let now = self.dev.clock.now();
        self.writer
            .as_ref()
            .map(|(w, t0)| (w.index(), w.steps(), w.bytes(), (now - *t0).as_secs_f32()))
    }
    /// Free bytes on the dataset's disk at the last check.
    pub fn free_bytes(&self) -> u64 {
        self.free
    }

    fn start(&mut self, task: u8) -> Result<Event, RecordError> {
        if self.free < self.min_free {
            log::error!(
                "record: only {} MiB free: not starting an episode",
                self.free >> 20
            );
            return Ok(Event::DiskFull);
        }
        self.task = task;
        let n = self.ds.next_index()?;
        let source = match self.assist.as_mut() {
            Some(a) => {
                a.begin(task, self.dev.clock.now())?;
                "teleop-assist"
            }
            None => "teleop",
        };
        let w = self.ds.begin(n, task, source, None)?;
        self.writer = Some((w, self.dev.clock.now()));
        self.pending_flags = 0;
        Ok(Event::Started(n))
    }

    /// End the episode being recorded with `outcome` (an episode without steps is dropped).
    fn end(&mut self, outcome: Outcome) -> Result<Event, RecordError> {
        let Some((w, _)) = self.writer.take() else {
            return Ok(Event::None);
        };
        if w.steps() == 0 {
            return Ok(Event::Discarded(w.index()));
        }
        let m = w.finish(outcome)?;
        Ok(Event::Kept(m.index, m.steps))
    }

    fn act(&mut self, a: Action) -> Result<Event, RecordError> {
        let recording = self.writer.is_some();
        Ok(match a {
            Action::StartStop if recording => self.end(Outcome::Unmarked)?,
            Action::StartStop => self.start(self.task)?,
            Action::Discard => match self.writer.take() {
                Some((w, _)) => Event::Discarded(w.index()),
                None => self
                    .ds
                    .discard_last()?
                    .map_or(Event::None, Event::Discarded),
            },
            Action::MarkSuccess | Action::MarkFailure => {
                let (outcome, flag) = if a == Action::MarkSuccess {
                    (Outcome::Success, flags::SUCCESS)
                } else {
                    (Outcome::Failure, flags::FAILURE)
                };
                if recording {
                    // The mark goes on the step of this tick, then the episode ends.
                    self.pending_flags |= flag;
                    self.record_step()?;
                    self.end(outcome)?
                } else {
                    self.ds
                        .mark_last(outcome)?
                        .map_or(Event::None, |n| Event::Marked(n, outcome))
                }
            }
            Action::Task(k)
                if !recording && (1..=self.ds.meta().tasks.len() as u8).contains(&k) =>
            {
                self.task = k;
                Event::None
            }
            Action::NextTask if !recording => {
                self.task = self.task % self.ds.meta().tasks.len() as u8 + 1;
                Event::None
            }
            Action::Home if !recording => {
                let clock = self.dev.clock.clone();
                self.dev
                    .arm
                    .home(clock.as_ref())
                    .map_err(RecordError::from)?;
                self.teleop.reset(home_pulses(&self.board.arm));
                Event::None
            }
            Action::Quit => Event::Quit,
            _ => Event::None,
        })
    }

    fn record_step(&mut self) -> Result<(), RecordError> {
        let Some((w, t0)) = self.writer.as_mut() else {
            return Ok(());
        };
        if self.frame.meta.is_none() {
            return Ok(());
        }
        self.pre.run_rgb(&self.frame, &mut self.rgb)?;
        let t = self.dev.clock.now() - *t0;
        let mut flags = std::mem::take(&mut self.pending_flags);
        if self.policy_drove {
            flags |= flags::PERTURBED;
        }
        w.push(&Step {
            t,
            pulses: self.dev.arm.last_commanded(),
            rgb: &self.rgb,
            flags,
        })?;
        Ok(())
    }

    /// One tick: buttons, input, frame, teleoperation, command, record. Returns the
    /// events of this tick (the first that is not `None`).
    pub fn tick(&mut self) -> Result<Event, RecordError> {
        let now = self.dev.clock.now();
        let dt = self
            .last_tick
            .map_or(Duration::from_millis(33), |t| now.saturating_sub(t));
        self.last_tick = Some(now);
        let mut event = Event::None;
        let note = |e: Event, event: &mut Event| {
            if *event == Event::None {
                *event = e;
            }
        };
        if now >= self.next_disk_check {
            self.next_disk_check = now + Duration::from_secs(1);
            self.free = free_bytes(self.ds.dir()).unwrap_or(u64::MAX);
            if self.free < self.min_free && self.writer.is_some() {
                log::error!(
                    "record: only {} MiB free: ending the episode",
                    self.free >> 20
                );
                self.end(Outcome::Unmarked)?;
                note(Event::DiskFull, &mut event);
            }
        }
        while let Some(b) = self.dev.buttons.poll(now) {
            let e = match b {
                ButtonEvent::Task(k) => {
                    self.end(Outcome::Unmarked)?;
                    self.start(k + 1)?
                }
                ButtonEvent::Stop => self.end(Outcome::Unmarked)?,
            };
            note(e, &mut event);
        }
        let input = self.input.poll(now)?;
        for a in input.actions.iter().copied() {
            let e = self.act(a)?;
            note(e, &mut event);
        }
        let fresh = self
            .dev
            .camera
            .latest(&mut self.frame)
            .map_err(RecordError::from)?
            .is_some();
        let n = self.board.arm.joints.len();
        let drove = std::mem::take(&mut self.policy_drove);
        let mut commanded = [0u16; crate::servo::MAX_ARM_JOINTS];
        let last = self.dev.arm.last_commanded();
        commanded[..last.len()].copy_from_slice(last);
        if let (Some(a), Some(_)) = (self.assist.as_mut(), self.writer.as_ref()) {
            let moves = self.teleop.moves(now, &input);
            if let Some((desired, period)) =
                a.step(now, &self.frame, fresh, &commanded[..n], moves)?
            {
                self.dev
                    .arm
                    .command(desired, period)
                    .map_err(RecordError::from)?;
                self.policy_drove = true;
            }
        }
        if !self.policy_drove {
            if drove {
                // The operator takes the arm from where the policy left it (a takeover,
                // or the episode's end).
                self.teleop
                    .reset(names_order(&self.board.arm, &commanded[..n]));
            }
            let p = self.teleop.step(dt, now, &input);
            let desired = board_order(&self.board.arm, &p);
            let period = dt.clamp(Duration::from_millis(10), Duration::from_millis(500));
            self.dev
                .arm
                .command(&desired[..n], period)
                .map_err(RecordError::from)?;
        }
        if fresh {
            self.record_step()?;
        }
        let led = match self.writer {
            Some(_) => LedState::Running(self.task - 1),
            None => LedState::Idle,
        };
        let _ = self.dev.leds.show(led, now);
        Ok(event)
    }

    /// End the episode being recorded (kept, unmarked) and home the arm: SIGTERM, quit.
    pub fn stop(&mut self) -> Result<Event, RecordError> {
        let e = self.end(Outcome::Unmarked)?;
        let clock = self.dev.clock.clone();
        self.dev
            .arm
            .home(clock.as_ref())
            .map_err(RecordError::from)?;
        self.dev.camera.stop();
        Ok(e)
    }
}

#[cfg(all(test, feature = "sim"))]
mod tests;
