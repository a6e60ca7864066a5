//! [`SimCamera`]: the simulator's [`Camera`], rendering the arm where the servos are.
//!
//! # Timing (on the shared clock)
//! Frame slots are due at `t0 + n / fps` (`t0` = `start`, or the re-plug). Like a real
//! newest-frame camera, the sensor "captures" every slot; `latest()` returns the newest
//! captured frame not yet returned — at most one per call — and the slots in between
//! count as `stats().dropped` (and as gaps in `sequence`). Only the returned frame is
//! actually rendered, with the pose of *now* (the emulator interpolates servo moves on
//! the same clock); `age` = now − the slot's time, so it is below one frame period
//! unless the loop is late.
//!
//! # Faults (through [`SimCameraHandle`], for tests and scripted runs)
//! - `set_stalled(true)`: the sensor captures nothing. `latest()` gives `Ok(None)`, and
//!   once no frame came for the V4L2 backend's limit, `max(2 s, 8 frame periods)`,
//!   `Err(Stalled { since })` with `since` growing. Un-stalling resumes at the next slot.
//! - `unplug()`: `latest()` is `Err(Lost)` until `replug()`; the first call after it
//!   counts a reopen (`stats().reopens`) and restarts the slot timeline there.
//!   `sequence` keeps counting (a real driver restarts at 0; the loop only looks at gaps).
//!
//! `stats().errors` counts fault *events* (each unplug, each stall that crossed the
//! limit) and render failures, not the calls that reported them.

use super::kinematics::{ArmModel, forward};
use super::render::Renderer;
use super::scene::{Object, Scene};
use crate::camera::{
    Camera, CameraConfig, CameraError, CameraStats, FrameBuf, FrameMeta, PixelFormat,
};
use crate::clock::Clock;
use crate::servo::emulator::Emulator;
use crate::servo::{ArmConfig, CHANNELS};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Where the simulated camera reads the arm's pose: the pulse each SSC-32U channel
/// outputs now, in µs (`None`: released or never commanded).
pub trait PulseSource: Send {
    /// The pulse on `channel` now, µs; `None` if it outputs none.
    fn pulse_us(&self, channel: u8) -> Option<f32>;
}

/// The SSC-32U emulator the simulator's `SimBus` drives (the interpolated pulse at the
/// emulator clock's now).
impl PulseSource for Arc<Mutex<Emulator>> {
    fn pulse_us(&self, channel: u8) -> Option<f32> {
        self.lock()
            .unwrap_or_else(|e| e.into_inner())
            .pulse_at(channel)
    }
}

/// A plain table of pulses (tests; scripted poses).
impl PulseSource for Arc<Mutex<[Option<f32>; CHANNELS]>> {
    fn pulse_us(&self, channel: u8) -> Option<f32> {
        self.lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(usize::from(channel))
            .copied()
            .flatten()
    }
}

#[derive(Debug, Default)]
struct Faults {
    stalled: AtomicBool,
    unplugged: AtomicBool,
}

/// Fault injection for a [`SimCamera`]; clone it freely (all clones act on one camera).
#[derive(Debug, Clone, Default)]
pub struct SimCameraHandle {
    faults: Arc<Faults>,
}

impl SimCameraHandle {
    /// While stalled the sensor delivers no frames.
    pub fn set_stalled(&self, stalled: bool) {
        self.faults.stalled.store(stalled, Ordering::SeqCst);
    }
    /// Pull the virtual USB cable: `latest()` fails with `CameraError::Lost`.
    pub fn unplug(&self) {
        self.faults.unplugged.store(true, Ordering::SeqCst);
    }
    /// Plug it back in: frames resume (and a reopen is counted).
    pub fn replug(&self) {
        self.faults.unplugged.store(false, Ordering::SeqCst);
    }
    /// Whether the sensor is stalled ([`SimCameraHandle::set_stalled`]).
    pub fn is_stalled(&self) -> bool {
        self.faults.stalled.load(Ordering::SeqCst)
    }
    /// Whether the camera is unplugged ([`SimCameraHandle::unplug`]).
    pub fn is_unplugged(&self) -> bool {
        self.faults.unplugged.load(Ordering::SeqCst)
    }
}

/// The simulated webcam.
pub struct SimCamera {
    renderer: Renderer,
    /// The physics' objects, copied into the renderer at each frame.
    objects: Option<Arc<Mutex<Vec<Object>>>>,
    model: ArmModel,
    pulses: Box<dyn PulseSource>,
    clock: Arc<dyn Clock>,
    handle: SimCameraHandle,
    fps: u32,
    format: PixelFormat,
    started: bool,
    /// Time of slot 0 of the current timeline.
    t0: Duration,
    /// The first slot not yet captured or skipped.
    next_slot: u64,
    /// Sequence number of the next frame returned.
    sequence: u32,
    /// When the newest frame was captured (or the stream started).
    last_frame: Duration,
    was_unplugged: bool,
    stall_reported: bool,
    stats: CameraStats,
}

impl SimCamera {
    /// A camera of `cfg`'s size, rate and format (YUYV or RGB24) looking at `scene`, with
    /// the arm of `arm` posed by `pulses`, on `clock`. Not started.
    pub fn new(
        cfg: &CameraConfig,
        arm: &ArmConfig,
        scene: Scene,
        clock: Arc<dyn Clock>,
        pulses: Box<dyn PulseSource>,
    ) -> Result<SimCamera, CameraError> {
        if !matches!(cfg.format, PixelFormat::Yuyv | PixelFormat::Rgb24) {
            return Err(CameraError::Negotiation {
                device: "sim-camera".into(),
                wanted: format!("{:?}", cfg.format),
                got: "yuyv or rgb24 (the simulator does not encode JPEG)".into(),
            });
        }
        Ok(SimCamera {
            renderer: Renderer::new(cfg.width, cfg.height, scene)?,
            objects: None,
            model: ArmModel::new(arm),
            pulses,
            clock,
            handle: SimCameraHandle::default(),
            fps: cfg.fps.max(1),
            format: cfg.format,
            started: false,
            t0: Duration::ZERO,
            next_slot: 0,
            sequence: 0,
            last_frame: Duration::ZERO,
            was_unplugged: false,
            stall_reported: false,
            stats: CameraStats::default(),
        })
    }

    /// Draw the objects in `objects` (kept up to date by whoever steps the physics) in
    /// every frame, over the scene's table.
    pub fn with_objects(mut self, objects: Arc<Mutex<Vec<Object>>>) -> SimCamera {
        self.objects = Some(objects);
        self
    }

    /// The fault-injection handle.
    pub fn handle(&self) -> SimCameraHandle {
        self.handle.clone()
    }

    /// The renderer (to change the scene, view or sensor look).
    pub fn renderer_mut(&mut self) -> &mut Renderer {
        &mut self.renderer
    }

    /// How long ago the newest frame was captured (or the stream started).
    pub fn since_last_frame(&self) -> Duration {
        self.clock.now().saturating_sub(self.last_frame)
    }

    /// The V4L2 backend's stall limit: `max(2 s, 8 frame periods)`.
    pub fn stall_after(&self) -> Duration {
        Duration::from_secs(2).max(Duration::from_secs(8) / self.fps)
    }

    fn slot_time(&self, n: u64) -> Duration {
        self.t0
            + Duration::from_nanos((u128::from(n) * 1_000_000_000 / u128::from(self.fps)) as u64)
    }

    /// The newest slot due at `now`.
    fn slot_at(&self, now: Duration) -> u64 {
        (now.saturating_sub(self.t0).as_nanos() * u128::from(self.fps) / 1_000_000_000) as u64
    }

    fn restart(&mut self, now: Duration) {
        self.t0 = now;
        self.next_slot = 0;
        self.last_frame = now;
        self.stall_reported = false;
    }
}

fn lost(what: &str) -> CameraError {
    CameraError::Lost {
        device: "sim-camera".into(),
        what: what.into(),
    }
}

impl Camera for SimCamera {
    fn name(&self) -> &str {
        "sim-camera"
    }

    fn start(&mut self) -> Result<(), CameraError> {
        if self.handle.is_unplugged() {
            return Err(CameraError::Open {
                device: "sim-camera".into(),
                source: std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "unplugged (SimCameraHandle::unplug)",
                ),
            });
        }
        self.restart(self.clock.now());
        self.was_unplugged = false;
        self.started = true;
        Ok(())
    }

    fn latest(&mut self, out: &mut FrameBuf) -> Result<Option<FrameMeta>, CameraError> {
        if !self.started {
            return Err(lost("not started"));
        }
        let now = self.clock.now();
        if self.handle.is_unplugged() {
            if !self.was_unplugged {
                self.was_unplugged = true;
                self.stats.errors += 1;
            }
            return Err(lost("unplugged (SimCameraHandle::unplug)"));
        }
        if self.was_unplugged {
            self.was_unplugged = false;
            self.stats.reopens += 1;
            self.restart(now);
        }
        let newest = self.slot_at(now);
        if self.handle.is_stalled() {
            // Slots pass with nothing captured.
            self.next_slot = self.next_slot.max(newest + 1);
            let since = now.saturating_sub(self.last_frame);
            if since > self.stall_after() {
                if !self.stall_reported {
                    self.stall_reported = true;
                    self.stats.errors += 1;
                }
                return Err(CameraError::Stalled {
                    device: "sim-camera".into(),
                    since,
                });
            }
            return Ok(None);
        }
        if newest < self.next_slot {
            return Ok(None);
        }
        let skipped = newest - self.next_slot;
        let captured = self.slot_time(newest);
        let meta = FrameMeta {
            sequence: self.sequence.wrapping_add(skipped as u32),
            age: now.saturating_sub(captured),
            width: self.renderer.width(),
            height: self.renderer.height(),
            format: self.format,
        };
        if let Some(objects) = &self.objects {
            let o = objects.lock().unwrap_or_else(|e| e.into_inner());
            self.renderer.set_objects(&o);
        }
        let pulses = &self.pulses;
        let arm = forward(&self.model.angles(|ch| pulses.pulse_us(ch)));
        if let Err(e) = self.renderer.render(&arm, out, meta) {
            self.stats.errors += 1;
            return Err(e);
        }
        self.stats.dropped += skipped;
        self.stats.frames += 1;
        self.sequence = meta.sequence.wrapping_add(1);
        self.next_slot = newest + 1;
        self.last_frame = captured;
        self.stall_reported = false;
        Ok(Some(meta))
    }

    fn max_frame_bytes(&self) -> usize {
        self.renderer.frame_bytes(self.format).unwrap_or(0)
    }

    fn stats(&self) -> CameraStats {
        self.stats
    }

    fn stop(&mut self) {
        self.started = false;
    }
}
