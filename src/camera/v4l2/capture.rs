//! The capture thread and the device handling under it: open and negotiate, stream,
//! close safely, reopen with backoff (see the parent module's docs).

use super::{BACKOFF_MAX, BACKOFF_START, FIRST_FRAME_GRACE, POLL, Shared, Want, monotonic_now};
use crate::camera::{CameraError, PixelFormat};
use std::sync::atomic::Ordering;
use std::time::Duration;
use v4l::buffer::{Flags, Type};
use v4l::io::mmap::Stream;
use v4l::io::traits::{CaptureStream, Stream as _};
use v4l::video::Capture;
use v4l::video::capture::Parameters;
use v4l::{Device, Format, FourCC};

pub(super) struct Opened {
    dev: Device,
    stream: Stream<'static>,
    /// Bytes per row the driver uses (YUYV; may be padded).
    stride: usize,
    /// Largest frame we copy out: packed YUYV, or the driver's MJPEG `sizeimage`.
    pub(super) max_frame: usize,
}

fn fourcc_of(format: PixelFormat) -> Option<FourCC> {
    match format {
        PixelFormat::Yuyv => Some(FourCC::new(b"YUYV")),
        PixelFormat::Mjpeg => Some(FourCC::new(b"MJPG")),
        PixelFormat::Rgb24 => None,
    }
}

/// Open `want.device`, negotiate, map the buffers (streaming starts at the first dequeue).
pub(super) fn open(want: &Want) -> Result<Opened, CameraError> {
    let device = want.device.clone();
    let io = |op: &'static str| {
        let device = device.clone();
        move |source| CameraError::Io { device, op, source }
    };
    let wanted = format!("{}x{} {:?}", want.width, want.height, want.format);
    let fourcc = fourcc_of(want.format).ok_or_else(|| CameraError::Negotiation {
        device: device.clone(),
        wanted: wanted.clone(),
        got: "nothing: V4L2 cameras are read as yuyv or mjpeg, not rgb24".into(),
    })?;
    let dev = Device::with_path(&want.device).map_err(|source| CameraError::Open {
        device: device.clone(),
        source,
    })?;
    let got = dev
        .set_format(&Format::new(want.width, want.height, fourcc))
        .map_err(io("VIDIOC_S_FMT"))?;
    if (got.width, got.height, got.fourcc) != (want.width, want.height, fourcc) {
        return Err(CameraError::Negotiation {
            device,
            wanted,
            got: format!("{}x{} {}", got.width, got.height, got.fourcc),
        });
    }
    match dev.set_params(&Parameters::with_fps(want.fps)) {
        Ok(p) if p.interval.numerator > 0 => {
            let fps = p.interval.denominator as f32 / p.interval.numerator as f32;
            if (fps - want.fps as f32).abs() > 0.5 {
                log::warn!(
                    "camera {device}: asked for {} fps, the driver granted {fps:.1}",
                    want.fps
                );
            }
        }
        Ok(_) => {}
        Err(e) => log::warn!(
            "camera {device}: cannot set {} fps (VIDIOC_S_PARM: {e}); using the driver's rate",
            want.fps
        ),
    }
    let mut stream = Stream::with_buffers(&dev, Type::VideoCapture, want.buffers)
        .map_err(io("VIDIOC_REQBUFS/mmap"))?;
    stream.set_timeout(POLL);
    let packed = want.width as usize * 2;
    let (stride, max_frame) = match want.format {
        PixelFormat::Mjpeg => (0, (got.size as usize).max(packed * want.height as usize)),
        _ => (
            (got.stride as usize).max(packed),
            packed * want.height as usize,
        ),
    };
    log::info!(
        "camera {device}: streaming {wanted} at {} fps, {} buffers",
        want.fps,
        want.buffers
    );
    Ok(Opened {
        dev,
        stream,
        stride,
        max_frame,
    })
}

/// Stop streaming and close without ever letting v4l's `Drop` panic (see module docs).
pub(super) fn close(device: &str, opened: Opened) {
    let Opened {
        dev, mut stream, ..
    } = opened;
    match stream.stop() {
        Ok(()) => drop(stream),
        Err(e) if e.raw_os_error() == Some(libc::ENODEV) => drop(stream),
        Err(e) => {
            log::error!(
                "camera {device}: STREAMOFF failed ({e}); leaking the stream rather than risking a panic"
            );
            std::mem::forget(stream);
        }
    }
    drop(dev);
}

/// Sleep `d` in short steps; false if asked to stop meanwhile.
fn nap(shared: &Shared, d: Duration) -> bool {
    let end = monotonic_now() + d;
    while monotonic_now() < end {
        if shared.stop.load(Ordering::Relaxed) {
            return false;
        }
        std::thread::sleep(POLL.min(end.saturating_sub(monotonic_now())));
    }
    !shared.stop.load(Ordering::Relaxed)
}

pub(super) fn capture_thread(shared: &Shared, want: &Want, first: Opened) {
    let mut back = vec![0u8; first.max_frame];
    let mut opened = Some(first);
    let mut backoff = BACKOFF_START;
    while !shared.stop.load(Ordering::Relaxed) {
        let o = match opened.take() {
            Some(o) => o,
            None => match open(want) {
                Ok(o) => {
                    Shared::add(&shared.reopens, 1);
                    log::info!("camera {}: reopened", want.device);
                    let mut f = shared.front();
                    f.down = None;
                    f.last_activity = monotonic_now() + FIRST_FRAME_GRACE;
                    o
                }
                Err(e) => {
                    Shared::add(&shared.errors, 1);
                    shared.front().down = Some(format!("reopen failed: {e}"));
                    if !nap(shared, backoff) {
                        break;
                    }
                    backoff = (backoff * 2).min(BACKOFF_MAX);
                    continue;
                }
            },
        };
        let mut o = o;
        let result = stream_frames(shared, want, &mut o, &mut back);
        close(&want.device, o);
        match result {
            Ok(()) => break,
            Err(what) => {
                Shared::add(&shared.errors, 1);
                log::warn!("camera {}: {what}; reopening", want.device);
                shared.front().down = Some(what);
                backoff = BACKOFF_START;
                if !nap(shared, backoff) {
                    break;
                }
            }
        }
    }
}

/// Capture until asked to stop (`Ok`) or the device fails (`Err(what)`).
fn stream_frames(
    shared: &Shared,
    want: &Want,
    o: &mut Opened,
    back: &mut Vec<u8>,
) -> Result<(), String> {
    let handle = o.stream.handle();
    let (rows, row_bytes) = (want.height as usize, want.width as usize * 2);
    let mut last_seq: Option<u32> = None;
    // Webcams take a moment to deliver the first frame after STREAMON.
    let mut last_frame = monotonic_now() + FIRST_FRAME_GRACE;
    // After a timeout of `next()` its buffer stays queued: dequeue directly first.
    let mut requeued = false;
    while !shared.stop.load(Ordering::Relaxed) {
        if requeued {
            match o.stream.dequeue() {
                // That frame is lost (its bytes are out of reach); the sequence gap counts it.
                Ok(_) => requeued = false,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) => return Err(format!("VIDIOC_DQBUF failed: {e}")),
            }
        } else {
            let (data, meta) = match o.stream.next() {
                Ok((data, meta)) => (data, *meta),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                    requeued = true;
                    check_stall(want, last_frame)?;
                    continue;
                }
                Err(e) => return Err(format!("capture failed: {e}")),
            };
            let now = monotonic_now();
            last_frame = now;
            if let Some(prev) = last_seq {
                Shared::add(
                    &shared.dropped,
                    meta.sequence.wrapping_sub(prev).saturating_sub(1) as u64,
                );
            }
            last_seq = Some(meta.sequence);
            let data = &data[..(meta.bytesused as usize).min(data.len())];
            // A newer frame is already waiting: this one would be replaced unread.
            let newer = handle.poll(libc::POLLIN, 0).unwrap_or(0) > 0;
            let len = if meta.flags.contains(Flags::ERROR) {
                None
            } else if want.format == PixelFormat::Mjpeg {
                (data.len() >= 2 && data.len() <= back.len() && data[..2] == [0xff, 0xd8])
                    .then_some(data.len())
            } else {
                (data.len() >= (rows - 1) * o.stride + row_bytes).then_some(rows * row_bytes)
            };
            match len {
                None => Shared::add(&shared.errors, 1),
                Some(_) if newer => Shared::add(&shared.dropped, 1),
                Some(n) => {
                    if want.format == PixelFormat::Mjpeg || o.stride == row_bytes {
                        back[..n].copy_from_slice(&data[..n]);
                    } else {
                        for r in 0..rows {
                            back[r * row_bytes..(r + 1) * row_bytes]
                                .copy_from_slice(&data[r * o.stride..r * o.stride + row_bytes]);
                        }
                    }
                    let ts = meta.timestamp;
                    let kernel = Duration::new(
                        ts.sec.max(0) as u64,
                        (ts.usec.clamp(0, 999_999) * 1000) as u32,
                    );
                    let monotonic =
                        meta.flags & Flags::TIMESTAMP_MASK == Flags::TIMESTAMP_MONOTONIC;
                    let captured = if monotonic && kernel > Duration::ZERO && kernel <= now {
                        kernel
                    } else {
                        now
                    };
                    publish(shared, back, n, meta.sequence, captured, now);
                }
            }
        }
        check_stall(want, last_frame)?;
    }
    Ok(())
}

/// `Err` once no frame has come for `stall_after`.
fn check_stall(want: &Want, last_frame: Duration) -> Result<(), String> {
    let since = monotonic_now().saturating_sub(last_frame);
    if since > want.stall_after() {
        return Err(format!("no frame for {since:?} (stalled or unplugged)"));
    }
    Ok(())
}

/// Swap the back buffer (holding `len` bytes) in as the newest frame.
fn publish(
    shared: &Shared,
    back: &mut Vec<u8>,
    len: usize,
    sequence: u32,
    captured: Duration,
    now: Duration,
) {
    let mut f = shared.front();
    std::mem::swap(&mut f.buf, back);
    if f.fresh {
        Shared::add(&shared.dropped, 1);
    }
    f.len = len;
    f.sequence = sequence;
    f.captured = captured;
    f.last_activity = now;
    f.fresh = true;
    f.down = None;
    drop(f);
    Shared::add(&shared.frames, 1);
}
