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
//! [`Runtime::start`] starts the camera, warms both models up, homes the arm and
//! reports ready (systemd `READY=1` in `armpilot run`). [`Runtime::stop`] homes (and
//! releases when configured). Nothing on the tick path allocates: every buffer is sized
//! in [`Runtime::new`] (`tests/alloc_loop.rs` counts).

pub mod devices;
pub mod reload;
pub mod simboard;
pub mod state;
pub mod stats;
mod tick;

use crate::buttons::{StatusLeds, TaskButtons};
use crate::camera::preprocess::Preprocessor;
use crate::camera::{Camera, CameraError, FrameBuf};
use crate::clock::Clock;
use crate::config::BoardConfig;
use crate::model::Bundle;
use crate::model::compat::{self, CompatError};
use crate::model::manifest::MAX_JOINTS;
use crate::policy::{Policy, PolicyError};
use crate::servo::arm::Arm;
use crate::servo::{ServoBus, ServoError};
use state::TaskState;
use stats::Stats;
use std::sync::Arc;
use std::time::Duration;
use thiserror::Error;

pub use tick::TickOutcome;

#[derive(Debug, Error)]
pub enum RuntimeError {
    #[error("bundle does not fit this board: {0}")]
    Compat(#[from] CompatError),
    #[error(transparent)]
    Camera(#[from] CameraError),
    #[error(transparent)]
    Servo(#[from] ServoError),
    #[error(transparent)]
    Policy(#[from] PolicyError),
    #[error("{0}")]
    Setup(String),
}

/// The devices the loop drives, real or simulated.
pub struct Devices {
    pub camera: Box<dyn Camera>,
    pub arm: Arm<Box<dyn ServoBus>>,
    pub buttons: Box<dyn TaskButtons>,
    pub leds: Box<dyn StatusLeds>,
    pub clock: Arc<dyn Clock>,
}

/// Settings resolved from the board config and the manifest.
#[derive(Debug, Clone)]
pub struct LoopSettings {
    pub period: Duration,
    pub max_frame_age: Duration,
    pub task_time_limit: Duration,
    pub stats_interval: Duration,
    pub bias: f32,
    pub seed: u64,
}

impl LoopSettings {
    pub fn resolve(board: &BoardConfig, bundle: &Bundle) -> LoopSettings {
        let m = bundle.manifest();
        let c = &board.control;
        let rate = c.rate_hz.unwrap_or(m.control.rate_hz);
        LoopSettings {
            period: Duration::from_secs_f32(1.0 / rate),
            max_frame_age: Duration::from_millis(board.camera.max_age_ms),
            task_time_limit: Duration::from_secs_f32(c.task_time_limit_s),
            stats_interval: Duration::from_secs_f32(c.stats_interval_s),
            bias: c.bias.unwrap_or(m.mdn.default_bias),
            seed: c.seed,
        }
    }
}

/// Model joint j drives board joint `map[j]`; the manifest maps its value to a pulse.
#[derive(Debug, Clone, Copy)]
struct JointMap {
    n: usize,
    board: [usize; MAX_JOINTS],
    offset: [f32; MAX_JOINTS],
    scale: [f32; MAX_JOINTS],
}

impl JointMap {
    fn new(board: &BoardConfig, bundle: &Bundle) -> JointMap {
        let m = bundle.manifest();
        let mut map = JointMap {
            n: m.joints.len(),
            board: [0; MAX_JOINTS],
            offset: [0.0; MAX_JOINTS],
            scale: [0.0; MAX_JOINTS],
        };
        for (j, spec) in m.joints.iter().enumerate() {
            // compat::check has made sure every model joint is a board joint.
            map.board[j] = board.arm.joint_index(&spec.name).unwrap_or(j);
            map.offset[j] = spec.pulse_offset;
            map.scale[j] = spec.pulse_scale;
        }
        map
    }
}

pub struct Runtime {
    board: BoardConfig,
    settings: LoopSettings,
    dev: Devices,
    policy: Policy,
    pre: Option<Preprocessor>,
    map: JointMap,
    frame: FrameBuf,
    image: Vec<f32>,
    y: [f32; MAX_JOINTS],
    desired: [f32; MAX_JOINTS],
    state: TaskState,
    stats: Stats,
    scratch: Box<[u32; stats::RING]>,
    summary_buf: String,
    next_deadline: Duration,
    next_summary: Duration,
    camera_ok: bool,
    started: bool,
    reload: Option<reload::Reloader>,
}

impl Runtime {
    /// Check the bundle against the board and size every buffer. Opens no device.
    pub fn new(board: BoardConfig, bundle: Bundle, dev: Devices) -> Result<Runtime, RuntimeError> {
        compat::check(bundle.manifest(), &board)?;
        let settings = LoopSettings::resolve(&board, &bundle);
        let map = JointMap::new(&board, &bundle);
        let policy = Policy::new(bundle, settings.bias, settings.seed);
        let image = vec![0.0; policy.image_len()];
        Ok(Runtime {
            board,
            settings,
            dev,
            policy,
            pre: None,
            map,
            frame: FrameBuf::with_capacity(0),
            image,
            y: [0.0; MAX_JOINTS],
            desired: [0.0; MAX_JOINTS],
            state: TaskState::Idle,
            stats: Stats::default(),
            scratch: Box::new([0; stats::RING]),
            summary_buf: String::with_capacity(stats::SUMMARY_CAPACITY),
            next_deadline: Duration::ZERO,
            next_summary: Duration::ZERO,
            camera_ok: true,
            started: false,
            reload: None,
        })
    }

    /// Open the camera, size the frame buffer, warm up both models, home the arm.
    pub fn start(&mut self) -> Result<(), RuntimeError> {
        self.dev.camera.start()?;
        self.frame = FrameBuf::with_capacity(self.dev.camera.max_frame_bytes());
        let c = &self.board.camera;
        self.pre = Some(Preprocessor::new(
            &self.policy.bundle().manifest().image,
            c.crop,
            c.width,
            c.height,
        )?);
        self.warm_up()?;
        self.dev.arm.set_reconnect_interval(Duration::from_millis(
            self.board.serial.reconnect_interval_ms,
        ));
        self.dev.arm.start(self.dev.clock.as_ref())?;
        let now = self.dev.clock.now();
        self.next_deadline = now;
        self.next_summary = now + self.settings.stats_interval;
        self.state = TaskState::Idle;
        let _ = self.dev.leds.show(self.state.leds(), now);
        self.started = true;
        log::info!(
            "started: model {} {}, {:.1} Hz, b = {}, arm {} homed",
            self.policy.bundle().manifest().model.name,
            self.policy.bundle().manifest().model.version,
            1.0 / self.settings.period.as_secs_f32(),
            self.settings.bias,
            self.dev.arm.firmware_version()
        );
        Ok(())
    }

    /// A few untimed ticks of the models, so the first real tick is not the slowest.
    fn warm_up(&mut self) -> Result<(), RuntimeError> {
        self.policy.reset(0)?;
        for _ in 0..3 {
            self.policy.tick(&self.image, &mut self.y)?;
        }
        self.policy.clear();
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
        if !self.started {
            return Ok(());
        }
        self.started = false;
        self.state = TaskState::Idle;
        self.policy.clear();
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

    pub fn state(&self) -> TaskState {
        self.state
    }
    pub fn stats(&self) -> &Stats {
        &self.stats
    }
    pub fn devices(&self) -> &Devices {
        &self.dev
    }
    pub fn devices_mut(&mut self) -> &mut Devices {
        &mut self.dev
    }
    pub fn settings(&self) -> &LoopSettings {
        &self.settings
    }
    pub fn policy(&self) -> &Policy {
        &self.policy
    }
    pub fn summary(&mut self) -> String {
        self.stats.summary(&mut self.scratch)
    }
    /// Live reload of new bundles (see [`reload`]).
    pub fn set_reloader(&mut self, r: reload::Reloader) {
        self.reload = Some(r);
    }
    pub fn reloader(&self) -> Option<&reload::Reloader> {
        self.reload.as_ref()
    }
    pub fn board(&self) -> &BoardConfig {
        &self.board
    }
    /// When the next tick is due (on the loop's clock).
    pub fn next_deadline(&self) -> Duration {
        self.next_deadline
    }
    /// The frame the last acting tick used (for contact sheets and snapshots).
    pub fn last_frame(&self) -> &FrameBuf {
        &self.frame
    }
}

impl Drop for Runtime {
    fn drop(&mut self) {
        if self.started
            && let Err(e) = self.stop()
        {
            log::error!("stop on drop: {e}");
        }
    }
}
