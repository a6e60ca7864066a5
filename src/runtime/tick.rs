//! One tick of the control loop. No allocation and no blocking I/O beyond the devices' own
//! (one serial write; homing after a stop, which is a deliberate slow move). Formatting
//! happens only off the steady path: the periodic summary line (into a buffer sized at
//! `new`) and the log line of a fault or a task change.

use super::state::{Action, FaultKind, StopReason, TaskState};
use super::stats::Stage;
use super::{Runtime, RuntimeError};
use crate::alloc_probe::in_device;
use crate::buttons::ButtonEvent;
use crate::model::manifest::MAX_JOINTS;
use crate::servo::ServoError;
use std::time::{Duration, Instant};

/// What a tick did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TickOutcome {
    /// Idle (or in a model fault): nothing commanded.
    Idle,
    /// A model command went to the arm.
    Commanded,
    /// Running, but no fresh frame: the arm holds.
    Held,
    /// The servo link is down; recovery is under way.
    LinkDown,
    /// The task ended this tick (stop, time limit, fault); the arm homed.
    Stopped(StopReason),
}

impl Runtime {
    /// One tick (does not sleep; [`Runtime::run`] sleeps to the next deadline).
    pub fn tick(&mut self) -> Result<TickOutcome, RuntimeError> {
        if self.running.is_none() {
            return Err(RuntimeError::NotStarted);
        }
        let t0 = Instant::now();
        let clock = self.dev.clock.clone();
        let now = clock.now();
        self.stats.counters.ticks += 1;
        if self
            .dump_request
            .swap(false, std::sync::atomic::Ordering::Relaxed)
            && let Some(f) = self.flight.as_mut()
        {
            f.dump("sigusr1");
        }
        let outcome = self.tick_inner(now)?;
        let (leds, shown) = (&mut self.dev.leds, self.state.leds());
        let _ = in_device(|| leds.show(shown, now));
        let took = t0.elapsed();
        self.stats.record(Stage::Tick, took);
        self.schedule();
        if now >= self.next_summary {
            self.next_summary = now + self.pipe.settings().stats_interval;
            self.stats
                .summary_into(&mut self.scratch, &mut self.summary_buf);
            log::info!("{}", self.summary_buf);
        }
        Ok(outcome)
    }

    /// Next deadline on the grid `start + k·period`, skipping missed slots (no catch-up).
    /// Overruns are judged on the loop's clock: on the robot that is real time (the
    /// tick's work included); on a stepped clock only simulated time counts (a slow
    /// home, an injected stall), so a simulation runs the same on any machine. The real
    /// cost of each tick is in the `tick` ring either way.
    fn schedule(&mut self) {
        let p = self.pipe.settings().period;
        self.next_deadline += p;
        let end = self.dev.clock.now();
        if self.next_deadline < end {
            self.stats.counters.overruns += 1;
            let behind = end - self.next_deadline;
            let skip = (behind.as_nanos() / p.as_nanos()) as u32 + 1;
            self.stats.counters.skipped += u64::from(skip);
            self.next_deadline += p * skip;
        }
    }

    fn tick_inner(&mut self, now: Duration) -> Result<TickOutcome, RuntimeError> {
        self.poll_reload();
        if self.state == TaskState::Fault(FaultKind::Link) {
            return Ok(self.recover_link());
        }
        let tasks = self.pipe.policy.bundle().manifest().tasks.len();
        while let Some(e) = in_device(|| self.dev.buttons.poll(now)) {
            if let ButtonEvent::Task(k) = e
                && usize::from(k) >= tasks
            {
                // Warned once; the rest are counted (a flood must not flood the log).
                self.stats.counters.unknown_task_presses += 1;
                if self.stats.counters.unknown_task_presses == 1 {
                    log::warn!(
                        "task button {} pressed, but the model has {tasks} tasks: ignored \
                         (further ones are counted in the stats, not logged)",
                        u16::from(k) + 1
                    );
                }
                continue;
            }
            match self.state.on_event(e, now, tasks) {
                Action::Start(k) => {
                    self.pipe.policy.reset(usize::from(k))?;
                    log::info!("task {} started", u16::from(k) + 1);
                }
                Action::Home => return Ok(self.end_task(StopReason::Button)),
                Action::None => {}
            }
        }
        if self
            .state
            .on_time(now, self.pipe.settings().task_time_limit)
            == Action::Home
        {
            return Ok(self.end_task(StopReason::TimeLimit));
        }
        if self.state.running_task().is_none() {
            return Ok(TickOutcome::Idle);
        }
        self.act()
    }

    /// Frame → network → arm, for a running task.
    fn act(&mut self) -> Result<TickOutcome, RuntimeError> {
        let Some(running) = self.running.as_mut() else {
            return Err(RuntimeError::NotStarted);
        };
        let mut stages = [Duration::ZERO; 6];
        let t = Instant::now();
        let (camera, frame) = (&mut self.dev.camera, &mut running.frame);
        let got = in_device(|| camera.latest(frame));
        stages[Stage::Frame as usize] = t.elapsed();
        self.stats
            .record(Stage::Frame, stages[Stage::Frame as usize]);
        let fresh = match got {
            Ok(Some(meta)) => {
                if !self.camera_ok {
                    self.camera_ok = true;
                    log::info!("camera {}: frames again", self.dev.camera.name());
                }
                meta.age <= self.pipe.settings().max_frame_age
            }
            Ok(None) => false,
            Err(e) => {
                self.stats.counters.camera_errors += 1;
                if self.camera_ok {
                    self.camera_ok = false;
                    log::warn!("{e}; holding the arm until frames return");
                    if let Some(f) = self.flight.as_mut() {
                        f.dump("camera-stall");
                    }
                }
                false
            }
        };
        if !fresh {
            self.stats.counters.stale += 1;
            return Ok(TickOutcome::Held);
        }
        let t = Instant::now();
        let pipe = &mut self.pipe;
        if let Err(e) = pipe.pre.run(&running.frame, &mut pipe.image) {
            self.stats.counters.camera_errors += 1;
            self.stats.counters.stale += 1;
            if self.camera_ok {
                self.camera_ok = false;
                log::warn!("{e}; holding the arm");
            }
            return Ok(TickOutcome::Held);
        }
        stages[Stage::Preprocess as usize] = t.elapsed();
        self.stats
            .record(Stage::Preprocess, stages[Stage::Preprocess as usize]);
        if pipe.policy.wants_pose() {
            // Where the arm was last told to be (after the safety stage), in model units.
            let mut pose = [0.0f32; MAX_JOINTS];
            pipe.map.pose_of(self.dev.arm.last_commanded(), &mut pose);
            pipe.policy.set_pose(&pose);
        }
        if let Some(f) = self.flight.as_mut() {
            f.begin(self.dev.clock.now(), &pipe.policy, &pipe.image);
        }
        let t = Instant::now();
        let encoded = pipe.policy.encode(&pipe.image);
        stages[Stage::Encoder as usize] = t.elapsed();
        self.stats
            .record(Stage::Encoder, stages[Stage::Encoder as usize]);
        let t = Instant::now();
        let decided = encoded.and_then(|()| pipe.policy.decide(&mut self.y));
        stages[Stage::Controller as usize] = t.elapsed();
        self.stats
            .record(Stage::Controller, stages[Stage::Controller as usize]);
        if let Err(e) = decided {
            self.stats.counters.model_faults += 1;
            log::error!("model fault, stopping the task: {e}");
            if let Some(f) = self.flight.as_mut() {
                f.end(None, self.dev.arm.last_commanded(), &stages);
                f.dump("model-fault");
            }
            if self.state.on_fault(FaultKind::Model) == Action::Home {
                self.home();
            }
            return Ok(TickOutcome::Stopped(StopReason::Fault));
        }
        self.pipe.map.pulses_into(&self.y, &mut self.desired);
        let t = Instant::now();
        let period = self.pipe.settings().period;
        let n = self.dev.arm.joints().len();
        let (arm, desired) = (&mut self.dev.arm, &self.desired[..n]);
        let sent = in_device(|| arm.command(desired, period));
        stages[Stage::Servo as usize] = t.elapsed();
        self.stats
            .record(Stage::Servo, stages[Stage::Servo as usize]);
        if let Some(f) = self.flight.as_mut() {
            let n = self.pipe.map.n;
            f.end(Some(&self.y[..n]), self.dev.arm.last_commanded(), &stages);
        }
        match sent {
            Ok(()) => {
                self.stats.counters.commands += 1;
                let r = self.dev.arm.last_safety_report();
                let corrected = r.non_finite + r.clamped + r.rate_limited > 0;
                if corrected {
                    self.stats.counters.safety_corrections += 1;
                }
                if let Some(f) = self.flight.as_mut()
                    && f.clamped(corrected)
                {
                    f.dump("safety-clamps");
                }
                Ok(TickOutcome::Commanded)
            }
            Err(e) if e.is_link_down() => {
                if let Some(f) = self.flight.as_mut() {
                    f.dump("link-lost");
                }
                Ok(self.link_lost(e))
            }
            Err(e) => {
                // Not the link (a refused command): the link stays up; stop and home.
                log::error!("{e}; stopping the task");
                if self.state.on_fault(FaultKind::Model) == Action::Home {
                    self.home();
                }
                Ok(TickOutcome::Stopped(StopReason::Fault))
            }
        }
    }

    pub(super) fn end_task(&mut self, why: StopReason) -> TickOutcome {
        log::info!("task stopped ({why:?}); homing");
        self.pipe.policy.clear();
        self.home();
        TickOutcome::Stopped(why)
    }

    /// Home at the homing speed; a link failure while homing becomes a link fault.
    fn home(&mut self) {
        if let Err(e) = self.dev.arm.home(self.dev.clock.as_ref()) {
            self.link_lost(e);
        }
    }

    fn link_lost(&mut self, e: ServoError) -> TickOutcome {
        self.stats.counters.link_faults += 1;
        log::error!("{e}; stopping the task, reconnecting");
        self.pipe.policy.clear();
        self.state.on_fault(FaultKind::Link);
        TickOutcome::LinkDown
    }

    fn recover_link(&mut self) -> TickOutcome {
        match self.dev.arm.try_recover(self.dev.clock.as_ref()) {
            Ok(true) => {
                self.state.on_link_recovered();
                TickOutcome::Idle
            }
            Ok(false) => TickOutcome::LinkDown,
            Err(e) => {
                log::error!("servo link recovery: {e}");
                TickOutcome::LinkDown
            }
        }
    }
}
