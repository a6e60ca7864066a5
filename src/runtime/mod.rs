//! The control loop: `new(config) → start() → tick()… → stop()`.
//!
//! # A tick (see [`tick`])
//! buttons → task state → newest camera frame (none new, or older than `camera.max_age_ms`:
//! hold and count a stale tick) → preprocess → encoder → one controller step per joint
//! with sampling → model value → pulse (the manifest's mapping) → safety stage → one
//! SSC-32U group move with `T` = the period. Every stage is timed into a fixed ring; a
//! one-line summary goes to the log every `control.stats_interval_s`.
//!
//! # Faults never leave the arm moving blindly
//! - Camera stall or error: no new command (the servos hold the last target); resumes when
//!   fresh frames return.
//! - Servo link lost: the task stops; the loop reconnects every
//!   `serial.reconnect_interval_ms`, handshakes, re-homes, then goes Idle.
//! - Model fault (non-finite mixture): the task stops and the arm homes; LEDs show fault.
//! - Overrun: counted; the next tick starts on the schedule grid (no catch-up burst).
//!
//! # Lifecycle
//! [`Runtime::new`] takes a bundle made ready by `pipeline::prepare` (checked against the
//! board, preprocessor built, models warmed up) and sizes the loop's own buffers;
//! [`Runtime::start`] starts the camera, sizes the frame buffer from it and homes the arm
//! (`armpilot run` then reports ready: systemd `READY=1`). Only a started runtime has a
//! frame buffer, so [`Runtime::tick`] before `start` is an error, never a tick on stale
//! data. [`Runtime::stop`] homes (and releases when configured). Nothing on the tick path
//! allocates (`tests/alloc_loop.rs` counts).

pub mod devices;
pub mod flight;
pub mod reload;
pub mod replay;
#[cfg(feature = "sim")]
pub mod simboard;
pub mod state;
pub mod stats;
mod tick;

use crate::board::BoardConfig;
use crate::buttons::{ButtonError, StatusLeds, TaskButtons};
use crate::camera::{Camera, CameraError, FrameBuf};
use crate::clock::Clock;
use crate::model::manifest::MAX_JOINTS;
pub use crate::pipeline::LoopSettings;
use crate::pipeline::Pipeline;
use crate::policy::{Policy, PolicyError};
use crate::servo::arm::Arm;
use crate::servo::{ServoBus, ServoError};
use state::TaskState;
use stats::Stats;
use std::sync::Arc;
use std::time::Duration;
use thiserror::Error;

pub use tick::TickOutcome;

/// What stops the loop (a fault the loop handles itself — a stalled camera, a lost link,
/// a model fault — is not an error: it is a [`TickOutcome`]).
#[derive(Debug, Error)]
pub enum RuntimeError {
    /// The camera cannot be opened or started.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// The servo controller cannot be opened, handshaken or homed.
    #[error(transparent)]
    Servo(#[from] ServoError),
    /// The buttons or LEDs cannot be opened.
    #[error(transparent)]
    Buttons(#[from] ButtonError),
    /// The policy refused a task change.
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// `tick` before `start` (or after `stop`).
    #[error("the control loop is not started (call start() first)")]
    NotStarted,
}

/// The devices the loop drives, real or simulated.
pub struct Devices {
    /// The camera the frames come from.
    pub camera: Box<dyn Camera>,
    /// The arm, over its servo bus.
    pub arm: Arm<Box<dyn ServoBus>>,
    /// The task-selection buttons.
    pub buttons: Box<dyn TaskButtons>,
    /// The status LEDs.
    pub leds: Box<dyn StatusLeds>,
    /// The clock the loop schedules ticks on.
    pub clock: Arc<dyn Clock>,
}

/// The frame buffer a started runtime owns (sized from the camera once it has started).
struct Running {
    frame: FrameBuf,
}

/// The control loop: `new` → `start` → `tick`… → `stop` (see the module docs).
pub struct Runtime {
    board: BoardConfig,
    dev: Devices,
    /// The bundle made ready for this board: policy, joint map, preprocessor, input.
    pipe: Pipeline,
    /// `Some` between `start` and `stop`: only a started runtime has a frame buffer.
    running: Option<Running>,
    y: [f32; MAX_JOINTS],
    desired: [f32; MAX_JOINTS],
    state: TaskState,
    stats: Stats,
    scratch: Box<[u32; stats::RING]>,
    summary_buf: String,
    next_deadline: Duration,
    next_summary: Duration,
    camera_ok: bool,
    reload: Option<reload::Reloader>,
    flight: Option<flight::Flight>,
    dump_request: Arc<std::sync::atomic::AtomicBool>,
}

impl Runtime {
    /// Take a prepared bundle (`pipeline::prepare`, which checked it against `board`) and
    /// size every buffer but the frame buffer. Opens no device.
    pub fn new(board: BoardConfig, pipe: Pipeline, dev: Devices) -> Result<Runtime, RuntimeError> {
        let flight = flight::Flight::new(&board, &pipe);
        Ok(Runtime {
            dev,
            pipe,
            running: None,
            y: [0.0; MAX_JOINTS],
            desired: [0.0; MAX_JOINTS],
            state: TaskState::Idle,
            stats: Stats::default(),
            scratch: Box::new([0; stats::RING]),
            summary_buf: String::with_capacity(stats::SUMMARY_CAPACITY),
            next_deadline: Duration::ZERO,
            next_summary: Duration::ZERO,
            camera_ok: true,
            reload: None,
            flight,
            dump_request: Arc::new(std::sync::atomic::AtomicBool::new(false)),
            board,
        })
    }

    /// Open the camera, size the frame buffer from it, home the arm. (The models were
    /// warmed up by `pipeline::prepare`.)
    pub fn start(&mut self) -> Result<(), RuntimeError> {
        if self.running.is_some() {
            return Ok(());
        }
        self.dev.camera.start()?;
        let frame = FrameBuf::with_capacity(self.dev.camera.max_frame_bytes());
        self.dev.arm.set_reconnect_interval(Duration::from_millis(
            self.board.serial.reconnect_interval_ms,
        ));
        self.dev.arm.start(self.dev.clock.as_ref())?;
        let now = self.dev.clock.now();
        self.next_deadline = now;
        self.next_summary = now + self.pipe.settings().stats_interval;
        self.state = TaskState::Idle;
        let _ = self.dev.leds.show(self.state.leds(), now);
        self.running = Some(Running { frame });
        let m = self.pipe.policy.bundle().manifest();
        log::info!(
            "started: model {} {}, {:.1} Hz, b = {}, arm {} homed",
            m.model.name,
            m.model.version,
            1.0 / self.pipe.settings().period.as_secs_f32(),
            self.pipe.settings().bias,
            self.dev.arm.firmware_version()
        );
        Ok(())
    }

    /// Run ticks on the schedule until `keep_going` says stop or `until` (clock time) passes.
    pub fn run(
        &mut self,
        mut keep_going: impl FnMut(&mut Runtime) -> bool,
        until: Option<Duration>,
    ) -> Result<(), RuntimeError> {
        loop {
            if !keep_going(self) || until.is_some_and(|u| self.dev.clock.now() >= u) {
                return Ok(());
            }
            self.tick()?;
            self.dev.clock.sleep_until(self.next_deadline);
        }
    }

    /// Home (release if configured) and stop the camera. Safe to call twice.
    pub fn stop(&mut self) -> Result<(), RuntimeError> {
        if self.running.take().is_none() {
            return Ok(());
        }
        self.state = TaskState::Idle;
        self.pipe.policy.clear();
        let r = if self.dev.arm.is_ready() {
            self.dev.arm.shutdown(self.dev.clock.as_ref())
        } else {
            Ok(())
        };
        self.dev.camera.stop();
        let _ = self
            .dev
            .leds
            .show(crate::buttons::LedState::Idle, self.dev.clock.now());
        log::info!("stopped: {}", self.stats.summary(&mut self.scratch));
        r.map_err(RuntimeError::from)
    }

    /// The task state (idle, running a task, fault…).
    pub fn state(&self) -> TaskState {
        self.state
    }
    /// The loop's per-stage timings and counters.
    pub fn stats(&self) -> &Stats {
        &self.stats
    }
    /// The devices the loop drives.
    pub fn devices(&self) -> &Devices {
        &self.dev
    }
    /// The devices the loop drives, mutable.
    pub fn devices_mut(&mut self) -> &mut Devices {
        &mut self.dev
    }
    /// The loop's settings (period, bias, stats interval…).
    pub fn settings(&self) -> &LoopSettings {
        self.pipe.settings()
    }
    /// The running policy (bundle, sampler).
    pub fn policy(&self) -> &Policy {
        &self.pipe.policy
    }
    /// The prepared bundle the loop runs.
    pub fn pipeline(&self) -> &Pipeline {
        &self.pipe
    }
    /// The one-line stats summary the loop logs.
    pub fn summary(&mut self) -> String {
        self.stats.summary(&mut self.scratch)
    }
    /// Set it (SIGUSR1 in `armpilot run`) to have the flight recorder write its ring at
    /// the next tick.
    pub fn dump_flag(&self) -> Arc<std::sync::atomic::AtomicBool> {
        self.dump_request.clone()
    }

    /// The flight recorder, when `recorder.seconds` > 0.
    pub fn flight(&self) -> Option<&flight::Flight> {
        self.flight.as_ref()
    }

    /// Live reload of new bundles (see [`reload`]).
    pub fn set_reloader(&mut self, r: reload::Reloader) {
        self.reload = Some(r);
    }
    /// The live reloader, if one is set.
    pub fn reloader(&self) -> Option<&reload::Reloader> {
        self.reload.as_ref()
    }
    /// The board configuration the loop runs with.
    pub fn board(&self) -> &BoardConfig {
        &self.board
    }
    /// When the next tick is due (on the loop's clock).
    pub fn next_deadline(&self) -> Duration {
        self.next_deadline
    }
    /// The frame the last acting tick used (for contact sheets and snapshots); `None`
    /// before `start` and after `stop`.
    pub fn last_frame(&self) -> Option<&FrameBuf> {
        self.running.as_ref().map(|r| &r.frame)
    }
}

impl Drop for Runtime {
    fn drop(&mut self) {
        if self.running.is_some()
            && let Err(e) = self.stop()
        {
            log::error!("stop on drop: {e}");
        }
    }
}
