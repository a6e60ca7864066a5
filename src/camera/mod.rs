//! Camera: frames from a USB webcam (V4L2), a folder of images, or the simulator.
//!
//! The camera knows nothing of the model: it fills [`FrameBuf`]s (`crate::frame`); the
//! model's image contract (`model::image`) turns a frame into the network's input.
//!
//! # Operator's manual
//! - Device node: `/dev/video0`; `board/99-armpilot.rules` names it `/dev/camera`. The
//!   service user must be in group `video`. The V4L2 backend is behind the cargo feature
//!   `v4l2` (it needs libclang at build time); the flashed binary is built with it.
//! - Formats: YUYV (uncompressed; preferred at 640×480) and MJPEG (needed by many webcams
//!   for 30 Hz at higher sizes). `camera.width/height/fps` are requested; what the driver
//!   granted is checked at start and reported.
//! - Only the newest frame matters: the capture thread keeps one, drops the rest, and
//!   counts them. A frame older than `camera.max_age_ms` is not acted on.
//!
//! # Layers
//! - [`Camera`]: the trait the control loop reads (newest frame, non-blocking).
//! - Backends: `v4l2` (feature), [`replay::ReplayCamera`], and the simulator's camera
//!   (`crate::sim`); [`open`] makes the configured one.
//! - `crate::frame::convert`: YUYV→RGB (BT.601 limited range), MJPEG decoding, RGB images.

pub mod replay;
#[cfg(feature = "v4l2")]
pub mod v4l2;

use crate::clock::Clock;
use crate::field::FieldError;
use crate::frame::{CROP_EXPECTED, crop_is_valid};
pub use crate::frame::{FrameBuf, FrameError, FrameMeta, PixelFormat};
use serde::Deserialize;
use std::sync::Arc;
use std::time::Duration;
use thiserror::Error;

/// Counters every backend keeps.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CameraStats {
    /// Frames captured.
    pub frames: u64,
    /// Frames captured but replaced by a newer one before anybody read them, plus
    /// sequence gaps reported by the driver.
    pub dropped: u64,
    /// Times a lost device was reopened.
    pub reopens: u64,
    /// Failures: lost or stalled streams, failed reopens, bad or undeliverable frames.
    pub errors: u64,
}

/// The control loop's view of a camera.
pub trait Camera: Send {
    /// What to name in errors (the device path, the folder, "sim-camera").
    fn name(&self) -> &str;
    /// Open the device, negotiate the format, start streaming.
    fn start(&mut self) -> Result<(), CameraError>;
    /// The newest frame not yet returned, copied into `out`; `Ok(None)` if there is none
    /// (never blocks). A lost device is an error here; the backend reopens it by itself.
    fn latest(&mut self, out: &mut FrameBuf) -> Result<Option<FrameMeta>, CameraError>;
    /// Largest frame in bytes, known after `start` (size `FrameBuf`s with it).
    fn max_frame_bytes(&self) -> usize;
    /// The counters so far.
    fn stats(&self) -> CameraStats;
    /// Stop streaming and close the device.
    fn stop(&mut self);
}

/// A camera failure.
#[derive(Debug, Error)]
pub enum CameraError {
    /// The device could not be opened.
    #[error(
        "camera {device}: cannot open: {source} (is it plugged in, and is the user in group video?)"
    )]
    Open {
        /// The device path (or `sim-camera`).
        device: String,
        /// The error from opening it.
        source: std::io::Error,
    },
    /// A device operation (an ioctl) failed.
    #[error("camera {device}: {op} failed: {source}")]
    Io {
        /// The device path.
        device: String,
        /// The operation, e.g. `VIDIOC_S_FMT`.
        op: &'static str,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The driver granted another size or pixel format than configured.
    #[error(
        "camera {device}: driver granted {got}, but {wanted} was configured (change camera.* in the board config)"
    )]
    Negotiation {
        /// The device path (or `sim-camera`).
        device: String,
        /// What was configured.
        wanted: String,
        /// What the driver granted.
        got: String,
    },
    /// No new frame for too long; the backend reopens the device.
    #[error("camera {device}: no frame for {since:?} (stalled or unplugged); reopening")]
    Stalled {
        /// The device path (or `sim-camera`).
        device: String,
        /// Time since the last frame.
        since: Duration,
    },
    /// The device is gone (or not started); the backend reopens it with backoff.
    #[error("camera {device}: device lost ({what}); reopening with backoff")]
    Lost {
        /// The device path (or `sim-camera`).
        device: String,
        /// Why it counts as lost.
        what: String,
    },
    /// A frame that does not fit its buffer or does not decode.
    #[error(transparent)]
    Frame(#[from] FrameError),
    /// The replay folder or one of its frames cannot be used.
    #[error("camera replay {path}: {what}")]
    Replay {
        /// The folder, the frame file, or `camera.replay_dir` when it is not set.
        path: String,
        /// What is wrong.
        what: String,
    },
    /// The backend is behind a cargo feature this build lacks.
    #[error("camera: backend {0:?} is not built in (rebuild with --features v4l2)")]
    NotBuilt(&'static str),
    /// The simulated camera cannot render what was asked.
    #[error("sim camera: {what}")]
    Sim {
        /// What it cannot render.
        what: String,
    },
    /// [`open`] was asked for `backend = "sim"`, which only the simulator can make.
    #[error(
        "camera: backend \"sim\" is the simulator's camera (made by armpilot::sim), not by camera::open"
    )]
    SimOnly,
}

/// Make the camera `[camera]` selects (not started: call [`Camera::start`]).
///
/// - `v4l2`: [`v4l2::V4l2Camera`] on `camera.device`; `CameraError::NotBuilt` in a build
///   without the `v4l2` feature. Its frame ages come from the kernel's `CLOCK_MONOTONIC`
///   timestamps, so it does not use `clock`.
/// - `replay`: [`replay::ReplayCamera`] on `camera.replay_dir`, paced by `clock`.
/// - `sim`: `CameraError::SimOnly` (the simulator builds its camera with its scene).
pub fn open(cfg: &CameraConfig, clock: Arc<dyn Clock>) -> Result<Box<dyn Camera>, CameraError> {
    match cfg.backend {
        #[cfg(feature = "v4l2")]
        CameraBackend::V4l2 => Ok(Box::new(v4l2::V4l2Camera::new(cfg))),
        #[cfg(not(feature = "v4l2"))]
        CameraBackend::V4l2 => Err(CameraError::NotBuilt("v4l2")),
        CameraBackend::Replay => Ok(Box::new(replay::ReplayCamera::from_config(cfg, clock)?)),
        CameraBackend::Sim => Err(CameraError::SimOnly),
    }
}

/// Which backend `[camera]` selects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CameraBackend {
    /// A V4L2 webcam (cargo feature `v4l2`).
    V4l2,
    /// A folder of recorded frames ([`replay::ReplayCamera`]).
    Replay,
    /// The simulator's rendered camera.
    Sim,
}

/// `[camera]` in the board config.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Where frames come from.
    pub backend: CameraBackend,
    /// V4L2 device node.
    #[serde(default = "default_device")]
    pub device: String,
    /// Folder of PNG/JPEG frames for `backend = "replay"`.
    #[serde(default)]
    pub replay_dir: Option<String>,
    /// Frame width in pixels (16..=4096; even for YUYV).
    pub width: u32,
    /// Frame height in pixels (16..=4096).
    pub height: u32,
    /// Frame rate in Hz (1..=240).
    pub fps: u32,
    /// Pixel format to request.
    pub format: PixelFormat,
    /// mmap buffers (2..=8; few keeps latency low).
    #[serde(default = "default_buffers")]
    pub buffers: u32,
    /// Frames older than this are not acted on (the arm holds).
    pub max_age_ms: u64,
    /// Overrides the model's crop `[x0, y0, x1, y1]` (fractions) for this camera mount.
    #[serde(default)]
    pub crop: Option<[f32; 4]>,
}

fn default_device() -> String {
    "/dev/camera".into()
}
fn default_buffers() -> u32 {
    3
}

impl CameraConfig {
    /// Check size, rate, buffers, max age, replay folder and crop.
    pub fn validate(&self) -> Result<(), FieldError> {
        if !(16..=4096).contains(&self.width) || !(16..=4096).contains(&self.height) {
            return Err(FieldError::new(
                "camera.width",
                "16..=4096 by 16..=4096 pixels",
            ));
        }
        if self.format == PixelFormat::Yuyv && !self.width.is_multiple_of(2) {
            return Err(FieldError::new("camera.width", "an even width for YUYV"));
        }
        if !(1..=240).contains(&self.fps) {
            return Err(FieldError::new("camera.fps", "1..=240"));
        }
        if !(2..=8).contains(&self.buffers) {
            return Err(FieldError::new("camera.buffers", "2..=8"));
        }
        if self.max_age_ms == 0 {
            return Err(FieldError::new("camera.max_age_ms", "a positive age"));
        }
        if self.backend == CameraBackend::Replay && self.replay_dir.is_none() {
            return Err(FieldError::new(
                "camera.replay_dir",
                "a folder of frames for backend = \"replay\"",
            ));
        }
        if let Some(crop) = self.crop
            && !crop_is_valid(crop)
        {
            return Err(FieldError::new("camera.crop", CROP_EXPECTED));
        }
        Ok(())
    }
}
