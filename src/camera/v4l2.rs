//! USB webcam through V4L2 (cargo feature `v4l2`, crate `v4l` 0.14, mmap streaming).
//!
//! # Operator's manual
//! - `camera.device` (default `/dev/camera`, the udev name of `/dev/video0`); the service
//!   user needs group `video`. `v4l2-ctl --list-formats-ext -d /dev/camera` shows what the
//!   camera offers; pick `camera.width/height/fps/format` from that list.
//! - At start the format is negotiated and what the driver granted is checked: a different
//!   size or pixel format is a start-up error (`CameraError::Negotiation`); a different
//!   frame rate only a warning (many webcams lower it in dim light).
//! - Unplugged or stalled (no frame for `max(2 s, 8 frame periods)`; the first frame after
//!   opening may take 3 s more): `latest()` reports `Lost`/`Stalled` while the capture
//!   thread closes the device and reopens it with exponential backoff (0.1 s doubling to
//!   5 s); `stats().reopens` counts the reopens, `stats().errors` failed attempts.
//!
//! # How it works
//! A capture thread owns the device. It dequeues every frame, skips a frame at once when
//! a newer one is already waiting in the driver's queue (draining it: only the newest
//! matters), copies the newest into a preallocated back buffer (trimmed to `bytesused` —
//! the mapped slice is the whole buffer — and repacked if the driver pads rows) and swaps
//! it with the front buffer under a mutex held only for the swap. `latest()` copies the
//! front buffer out under the same short lock. Replaced-before-read frames and driver
//! sequence gaps count as dropped. Frame age = `CLOCK_MONOTONIC` now − the kernel's
//! (monotonic) buffer timestamp.
//!
//! # v4l 0.14 pitfalls handled here
//! - After `next()` times out its buffer is still queued, and the next `next()` would
//!   queue it again (EINVAL): after a timeout we call `dequeue()` directly until a buffer
//!   comes back (its frame is discarded and counted as dropped), then resume `next()`.
//! - `Stream`'s `Drop` panics when STREAMOFF fails with anything but ENODEV, and the
//!   flashed binary is built with `panic = "abort"` (so `catch_unwind` would not help):
//!   we issue STREAMOFF ourselves first; if it fails with anything but ENODEV the stream
//!   is `std::mem::forget`-ten (leaking its mappings and file descriptor, logged) instead
//!   of dropped, so an unplug can never take the process down.

use super::{Camera, CameraConfig, CameraError, CameraStats, FrameBuf, FrameMeta, PixelFormat};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

mod capture;
use capture::{capture_thread, open};

const BACKOFF_START: Duration = Duration::from_millis(100);
const BACKOFF_MAX: Duration = Duration::from_secs(5);
/// Extra time the first frame after (re)opening may take before it counts as a stall.
const FIRST_FRAME_GRACE: Duration = Duration::from_secs(3);
/// Poll timeout of one dequeue: how quickly `stop` is noticed.
const POLL: Duration = Duration::from_millis(100);

/// What `[camera]` asked for.
#[derive(Debug, Clone)]
struct Want {
    device: String,
    width: u32,
    height: u32,
    fps: u32,
    format: PixelFormat,
    buffers: u32,
}

impl Want {
    fn stall_after(&self) -> Duration {
        Duration::from_secs(2).max(Duration::from_secs(8) / self.fps.max(1))
    }
}

/// The front buffer and what the loop has not seen yet.
struct Front {
    buf: Vec<u8>,
    len: usize,
    sequence: u32,
    captured: Duration,
    fresh: bool,
    /// When the newest frame (or the stream start) happened, `CLOCK_MONOTONIC`.
    last_activity: Duration,
    /// Set while the device is lost: what happened.
    down: Option<String>,
}

struct Shared {
    front: Mutex<Front>,
    stop: AtomicBool,
    frames: AtomicU64,
    dropped: AtomicU64,
    reopens: AtomicU64,
    errors: AtomicU64,
}

impl Shared {
    fn front(&self) -> MutexGuard<'_, Front> {
        self.front.lock().unwrap_or_else(|p| p.into_inner())
    }
    fn add(c: &AtomicU64, n: u64) {
        c.fetch_add(n, Ordering::Relaxed);
    }
}

/// A V4L2 capture device (see the module docs).
pub struct V4l2Camera {
    want: Want,
    shared: Option<Arc<Shared>>,
    thread: Option<JoinHandle<()>>,
    max_frame: usize,
}

/// `CLOCK_MONOTONIC` now.
pub fn monotonic_now() -> Duration {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec to write into; CLOCK_MONOTONIC always exists.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

impl V4l2Camera {
    /// For `[camera]` (nothing is opened before [`Camera::start`]).
    pub fn new(cfg: &CameraConfig) -> V4l2Camera {
        V4l2Camera {
            want: Want {
                device: cfg.device.clone(),
                width: cfg.width,
                height: cfg.height,
                fps: cfg.fps,
                format: cfg.format,
                buffers: cfg.buffers,
            },
            shared: None,
            thread: None,
            max_frame: 0,
        }
    }
}

impl Camera for V4l2Camera {
    fn name(&self) -> &str {
        &self.want.device
    }

    fn start(&mut self) -> Result<(), CameraError> {
        if self.thread.is_some() {
            return Ok(());
        }
        let opened = open(&self.want)?;
        self.max_frame = opened.max_frame;
        let shared = Arc::new(Shared {
            front: Mutex::new(Front {
                buf: vec![0; opened.max_frame],
                len: 0,
                sequence: 0,
                captured: Duration::ZERO,
                fresh: false,
                last_activity: monotonic_now() + FIRST_FRAME_GRACE,
                down: None,
            }),
            stop: AtomicBool::new(false),
            frames: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            reopens: AtomicU64::new(0),
            errors: AtomicU64::new(0),
        });
        let (s, want) = (shared.clone(), self.want.clone());
        let thread = std::thread::Builder::new()
            .name("camera-capture".into())
            .spawn(move || capture_thread(&s, &want, opened))
            .map_err(|source| CameraError::Io {
                device: self.want.device.clone(),
                op: "spawn capture thread",
                source,
            })?;
        self.shared = Some(shared);
        self.thread = Some(thread);
        Ok(())
    }

    fn latest(&mut self, out: &mut FrameBuf) -> Result<Option<FrameMeta>, CameraError> {
        let device = || self.want.device.clone();
        let (Some(shared), Some(thread)) = (&self.shared, &self.thread) else {
            return Err(CameraError::Lost {
                device: device(),
                what: "not started".into(),
            });
        };
        if thread.is_finished() {
            return Err(CameraError::Lost {
                device: device(),
                what: "the capture thread ended".into(),
            });
        }
        let mut f = shared.front();
        if let Some(what) = &f.down {
            return Err(CameraError::Lost {
                device: device(),
                what: what.clone(),
            });
        }
        let now = monotonic_now();
        if !f.fresh {
            let since = now.saturating_sub(f.last_activity);
            if since > self.want.stall_after() {
                return Err(CameraError::Stalled {
                    device: device(),
                    since,
                });
            }
            return Ok(None);
        }
        let meta = FrameMeta {
            sequence: f.sequence,
            age: now.saturating_sub(f.captured),
            width: self.want.width,
            height: self.want.height,
            format: self.want.format,
        };
        out.fill(&f.buf[..f.len], meta)?;
        f.fresh = false;
        Ok(Some(meta))
    }

    fn max_frame_bytes(&self) -> usize {
        self.max_frame
    }

    fn stats(&self) -> CameraStats {
        let Some(s) = &self.shared else {
            return CameraStats::default();
        };
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        CameraStats {
            frames: get(&s.frames),
            dropped: get(&s.dropped),
            reopens: get(&s.reopens),
            errors: get(&s.errors),
        }
    }

    fn stop(&mut self) {
        if let Some(s) = &self.shared {
            s.stop.store(true, Ordering::Relaxed);
        }
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            log::error!("camera {}: the capture thread panicked", self.want.device);
        }
    }
}

impl Drop for V4l2Camera {
    fn drop(&mut self) {
        self.stop();
    }
}
