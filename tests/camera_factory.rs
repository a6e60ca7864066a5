//! `camera::open` for each backend, and the V4L2 backend's start-up errors (which need
//! no camera: a missing device node, and a node that is not a video device).

use armpilot::camera::{self, CameraBackend, CameraConfig, CameraError, FrameBuf, PixelFormat};
use armpilot::clock::{Clock, SteppedClock};
use std::sync::Arc;

fn config(backend: CameraBackend, device: &str, format: PixelFormat) -> CameraConfig {
    CameraConfig {
        backend,
        device: device.into(),
        replay_dir: None,
        width: 64,
        height: 48,
        fps: 10,
        format,
        buffers: 3,
        max_age_ms: 200,
        crop: None,
    }
}

fn clock() -> Arc<dyn Clock> {
    Arc::new(SteppedClock::new())
}

#[test]
fn replay_backend_serves_rgb24_frames() {
    let dir = tempfile::tempdir().unwrap();
    image::RgbImage::from_pixel(64, 48, image::Rgb([1, 2, 3]))
        .save(dir.path().join("a.png"))
        .unwrap();
    let mut cfg = config(CameraBackend::Replay, "", PixelFormat::Yuyv);
    cfg.replay_dir = Some(dir.path().display().to_string());
    let mut cam = camera::open(&cfg, clock()).unwrap();
    assert_eq!(cam.name(), dir.path().display().to_string());
    cam.start().unwrap();
    let mut buf = FrameBuf::with_capacity(cam.max_frame_bytes());
    let meta = cam.latest(&mut buf).unwrap().expect("a frame at t = 0");
    assert_eq!(
        (meta.width, meta.height, meta.format),
        (64, 48, PixelFormat::Rgb24)
    );
    assert_eq!(&buf.bytes()[..3], &[1, 2, 3]);
    assert_eq!(cam.stats().frames, 1);
    cam.stop();
}

#[test]
fn replay_without_a_folder_and_sim_are_refused() {
    let cfg = config(CameraBackend::Replay, "", PixelFormat::Yuyv);
    let e = camera::open(&cfg, clock()).err().unwrap();
    assert!(e.to_string().contains("replay_dir"), "{e}");
    let e = camera::open(&config(CameraBackend::Sim, "", PixelFormat::Yuyv), clock())
        .err()
        .unwrap();
    assert!(
        matches!(e, CameraError::SimOnly) && e.to_string().contains("simulator"),
        "{e}"
    );
}

#[cfg(not(feature = "v4l2"))]
#[test]
fn v4l2_needs_the_feature() {
    let e = camera::open(
        &config(CameraBackend::V4l2, "/dev/video0", PixelFormat::Yuyv),
        clock(),
    )
    .err()
    .unwrap();
    assert!(
        matches!(e, CameraError::NotBuilt("v4l2")) && e.to_string().contains("--features v4l2"),
        "{e}"
    );
}

#[cfg(feature = "v4l2")]
#[test]
fn v4l2_start_errors_name_the_device() {
    let missing = "/dev/armpilot-no-such-camera";
    let mut cam = camera::open(
        &config(CameraBackend::V4l2, missing, PixelFormat::Yuyv),
        clock(),
    )
    .unwrap();
    assert_eq!(cam.name(), missing);
    assert!(
        cam.latest(&mut FrameBuf::with_capacity(16)).is_err(),
        "not started: an error, not a panic"
    );
    let e = cam.start().unwrap_err();
    assert!(matches!(e, CameraError::Open { .. }), "{e}");
    assert!(
        e.to_string().contains(missing) && e.to_string().contains("group video"),
        "{e}"
    );

    // /dev/null opens but is no video device: the format ioctl fails, named.
    let mut cam = camera::open(
        &config(CameraBackend::V4l2, "/dev/null", PixelFormat::Mjpeg),
        clock(),
    )
    .unwrap();
    let e = cam.start().unwrap_err();
    assert!(
        matches!(
            e,
            CameraError::Io {
                op: "VIDIOC_S_FMT",
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("/dev/null"), "{e}");
    cam.stop(); // stopping a camera that never started is fine

    let mut cam = camera::open(
        &config(CameraBackend::V4l2, "/dev/null", PixelFormat::Rgb24),
        clock(),
    )
    .unwrap();
    let e = cam.start().unwrap_err();
    assert!(
        matches!(e, CameraError::Negotiation { .. }) && e.to_string().contains("rgb24"),
        "{e}"
    );
}
