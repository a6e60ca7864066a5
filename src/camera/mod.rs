//! Camera: frames from a USB webcam (V4L2), a folder of images, or the simulator, and the
//! preprocessing that turns any of them into the network's input.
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
//! - [`preprocess::Preprocessor`]: crop → resize → RGB → normalised CHW f32 (preallocated).
//! - Backends: `v4l2` (feature), [`replay::ReplayCamera`], and the simulator's camera
//!   (`crate::sim`); [`open`] makes the configured one.
//! - [`convert`]: YUYV→RGB (BT.601 limited range), MJPEG decoding, [`convert::to_rgb_image`].

pub mod convert;
pub mod preprocess;
pub mod replay;
#[cfg(feature = "v4l2")]
pub mod v4l2;

use crate::clock::Clock;
use serde::Deserialize;
use std::sync::Arc;
use std::time::Duration;
use thiserror::Error;

/// How a frame's bytes are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PixelFormat {
    /// YUV 4:2:2, Y0 U Y1 V, 2 bytes per pixel.
    Yuyv,
    /// Motion-JPEG: one JPEG per frame.
    Mjpeg,
    /// Packed RGB, 3 bytes per pixel (replay and simulator).
    Rgb24,
}

/// What came with a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameMeta {
    /// Driver sequence number (gaps = frames the driver dropped).
    pub sequence: u32,
    /// Age of the frame when [`Camera::latest`] returned it (capture timestamp → now).
    pub age: Duration,
    pub width: u32,
    pub height: u32,
    pub format: PixelFormat,
}

/// A frame buffer sized once at start-up and reused for every frame.
#[derive(Debug)]
pub struct FrameBuf {
    data: Vec<u8>,
    len: usize,
    pub meta: Option<FrameMeta>,
}

impl FrameBuf {
    /// A buffer that holds frames of up to `capacity` bytes.
    pub fn with_capacity(capacity: usize) -> Self {
        FrameBuf {
            data: vec![0; capacity],
            len: 0,
            meta: None,
        }
    }
    pub fn capacity(&self) -> usize {
        self.data.len()
    }
    /// The frame's bytes (`bytesused`, not the whole buffer).
    pub fn bytes(&self) -> &[u8] {
        &self.data[..self.len]
    }
    /// Copy `src` in; errors (without touching the old frame) if it does not fit.
    pub fn fill(&mut self, src: &[u8], meta: FrameMeta) -> Result<(), CameraError> {
        if src.len() > self.data.len() {
            return Err(CameraError::FrameTooLarge {
                len: src.len(),
                capacity: self.data.len(),
            });
        }
        self.data[..src.len()].copy_from_slice(src);
        self.len = src.len();
        self.meta = Some(meta);
        Ok(())
    }
    /// Write in place: `f` gets the whole buffer and returns how many bytes it wrote.
    pub fn fill_with(&mut self, meta: FrameMeta, f: impl FnOnce(&mut [u8]) -> usize) {
        let n = f(&mut self.data);
        self.len = n.min(self.data.len());
        self.meta = Some(meta);
    }
}

/// Counters every backend keeps.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CameraStats {
    pub frames: u64,
    /// Frames captured but replaced by a newer one before anybody read them, plus
    /// sequence gaps reported by the driver.
    pub dropped: u64,
    pub reopens: u64,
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
    fn stats(&self) -> CameraStats;
    /// Stop streaming and close the device.
    fn stop(&mut self);
}

#[derive(Debug, Error)]
pub enum CameraError {
    #[error(
        "camera {device}: cannot open: {source} (is it plugged in, and is the user in group video?)"
    )]
    Open {
        device: String,
        source: std::io::Error,
    },
    #[error("camera {device}: {op} failed: {source}")]
    Io {
        device: String,
        op: &'static str,
        source: std::io::Error,
    },
    #[error(
        "camera {device}: driver granted {got}, but {wanted} was configured (change camera.* in the board config)"
    )]
    Negotiation {
        device: String,
        wanted: String,
        got: String,
    },
    #[error("camera {device}: no frame for {since:?} (stalled or unplugged); reopening")]
    Stalled { device: String, since: Duration },
    #[error("camera {device}: device lost ({what}); reopening with backoff")]
    Lost { device: String, what: String },
    #[error("camera: frame of {len} bytes does not fit the {capacity}-byte buffer")]
    FrameTooLarge { len: usize, capacity: usize },
    #[error("camera: frame is {got} bytes, a {width}x{height} {format:?} frame needs {need}")]
    ShortFrame {
        width: u32,
        height: u32,
        format: PixelFormat,
        got: usize,
        need: usize,
    },
    #[error("camera: cannot decode {format:?} frame: {what}")]
    Decode { format: PixelFormat, what: String },
    #[error("camera replay {path}: {what}")]
    Replay { path: String, what: String },
    #[error("camera: backend {0:?} is not built in (rebuild with --features v4l2)")]
    NotBuilt(&'static str),
    /// Preprocessor set-up, or a frame that does not match it.
    #[error("camera preprocessing: {0}")]
    Preprocess(String),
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
    V4l2,
    Replay,
    Sim,
}

/// `[camera]` in the board config.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub backend: CameraBackend,
    /// V4L2 device node.
    #[serde(default = "default_device")]
    pub device: String,
    /// Folder of PNG/JPEG frames for `backend = "replay"`.
    #[serde(default)]
    pub replay_dir: Option<String>,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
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
    pub fn validate(&self) -> Result<(), (String, String)> {
        if !(16..=4096).contains(&self.width) || !(16..=4096).contains(&self.height) {
            return Err((
                "camera.width".into(),
                "16..=4096 by 16..=4096 pixels".into(),
            ));
        }
        if self.format == PixelFormat::Yuyv && !self.width.is_multiple_of(2) {
            return Err(("camera.width".into(), "an even width for YUYV".into()));
        }
        if !(1..=240).contains(&self.fps) {
            return Err(("camera.fps".into(), "1..=240".into()));
        }
        if !(2..=8).contains(&self.buffers) {
            return Err(("camera.buffers".into(), "2..=8".into()));
        }
        if self.max_age_ms == 0 {
            return Err(("camera.max_age_ms".into(), "a positive age".into()));
        }
        if self.backend == CameraBackend::Replay && self.replay_dir.is_none() {
            return Err((
                "camera.replay_dir".into(),
                "a folder of frames for backend = \"replay\"".into(),
            ));
        }
        if let Some([x0, y0, x1, y1]) = self.crop
            && !(0.0 <= x0 && x0 < x1 && x1 <= 1.0 && 0.0 <= y0 && y0 < y1 && y1 <= 1.0)
        {
            return Err((
                "camera.crop".into(),
                "[x0, y0, x1, y1] fractions, 0 <= x0 < x1 <= 1".into(),
            ));
        }
        Ok(())
    }
}
