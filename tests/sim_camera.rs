//! `SimCamera` on a stepped clock: frame slots, drops, ages, poses from the SSC-32U
//! emulator, and the stall / unplug faults.

use armpilot::board::BoardConfig;
use armpilot::camera::{Camera, CameraError, CameraStats, FrameBuf, PixelFormat};
use armpilot::clock::{Clock, SteppedClock};
use armpilot::servo::CHANNELS;
use armpilot::servo::emulator::Emulator;
use armpilot::sim::scene::Scene;
use armpilot::sim::yuv::Look;
use armpilot::sim::{PulseSource, SimCamera};
use std::sync::{Arc, Mutex};
use std::time::Duration;

type Table = Arc<Mutex<[Option<f32>; CHANNELS]>>;

fn board() -> BoardConfig {
    BoardConfig::parse(include_str!("../board/sim.toml"), "board/sim.toml").unwrap()
}

fn ms(n: u64) -> Duration {
    Duration::from_millis(n)
}

/// A started 640×480 YUYV camera at 30 fps on a fresh clock, posed by a pulse table.
fn camera() -> (SimCamera, SteppedClock, Table, FrameBuf) {
    let board = board();
    let clock = SteppedClock::new();
    let table: Table = Arc::new(Mutex::new([None; CHANNELS]));
    let mut cam = SimCamera::new(
        &board.camera,
        &board.arm,
        Scene::default(),
        Arc::new(clock.clone()),
        Box::new(table.clone()),
    )
    .unwrap();
    cam.renderer_mut().set_look(Look::CLEAN);
    cam.start().unwrap();
    let buf = FrameBuf::with_capacity(cam.max_frame_bytes());
    (cam, clock, table, buf)
}

#[test]
fn newest_frame_at_fps_with_sequence_drops_and_age() {
    let (mut cam, clock, _, mut buf) = camera();
    assert_eq!(cam.max_frame_bytes(), 640 * 480 * 2);
    let m = cam.latest(&mut buf).unwrap().expect("a frame at start");
    assert_eq!(
        (m.sequence, m.age, m.width, m.height, m.format),
        (0, ms(0), 640, 480, PixelFormat::Yuyv)
    );
    assert_eq!(buf.bytes().len(), 640 * 480 * 2);
    assert_eq!(buf.meta, Some(m));
    assert_eq!(
        cam.latest(&mut buf).unwrap(),
        None,
        "a frame is returned once"
    );
    clock.advance(ms(20));
    assert_eq!(
        cam.latest(&mut buf).unwrap(),
        None,
        "the next slot is at 33.3 ms"
    );
    clock.advance(ms(20)); // 40 ms: slot 1 (33.3 ms)
    let m = cam.latest(&mut buf).unwrap().unwrap();
    assert_eq!(m.sequence, 1);
    assert_eq!(m.age, Duration::from_nanos(40_000_000 - 33_333_333));
    clock.advance(ms(100)); // 140 ms: slots 2, 3, 4 captured, only 4 returned
    let m = cam.latest(&mut buf).unwrap().unwrap();
    assert_eq!(m.sequence, 4, "gaps in the sequence are the dropped frames");
    assert_eq!(m.age, Duration::from_nanos(140_000_000 - 133_333_333));
    assert_eq!(
        cam.latest(&mut buf).unwrap(),
        None,
        "at most one frame per call"
    );
    assert_eq!(
        cam.stats(),
        CameraStats {
            frames: 3,
            dropped: 2,
            reopens: 0,
            errors: 0
        }
    );
}

#[test]
fn the_pose_follows_the_emulated_servos() {
    let board = board();
    let clock = SteppedClock::new();
    let shared: Arc<dyn Clock> = Arc::new(clock.clone());
    let emu = Emulator::shared(shared.clone());
    let mut cam = SimCamera::new(
        &board.camera,
        &board.arm,
        Scene::default(),
        shared.clone(),
        Box::new(emu.clone()),
    )
    .unwrap();
    cam.renderer_mut().set_look(Look::CLEAN);
    // The same camera posed by a plain table, to check the emulator's pose frame by frame.
    let table: Table = Arc::new(Mutex::new([None; CHANNELS]));
    let mut twin = SimCamera::new(
        &board.camera,
        &board.arm,
        Scene::default(),
        shared,
        Box::new(table.clone()),
    )
    .unwrap();
    twin.renderer_mut().set_look(Look::CLEAN);
    cam.start().unwrap();
    twin.start().unwrap();
    let (mut a, mut b) = (
        FrameBuf::with_capacity(cam.max_frame_bytes()),
        FrameBuf::with_capacity(cam.max_frame_bytes()),
    );

    emu.lock()
        .unwrap()
        .feed(b"#0P1500#1P1500#2P1250#3P1500#4P1350#5P1600\r");
    emu.lock()
        .unwrap()
        .feed(b"#0P2100#1P1900#3P1100#5P2400T1000\r");
    let mut frames = Vec::new();
    for step in 0..3 {
        let expect: [Option<f32>; 6] = match step {
            0 => [1500.0, 1500.0, 1250.0, 1500.0, 1350.0, 1600.0],
            1 => [1800.0, 1700.0, 1250.0, 1300.0, 1350.0, 2000.0],
            _ => [2100.0, 1900.0, 1250.0, 1100.0, 1350.0, 2400.0],
        }
        .map(Some);
        for (ch, want) in expect.iter().enumerate() {
            let got = emu.pulse_us(ch as u8).unwrap();
            assert!(
                (got - want.unwrap()).abs() < 0.5,
                "step {step} ch {ch}: {got}"
            );
        }
        table.lock().unwrap()[..6].copy_from_slice(&expect);
        cam.latest(&mut a).unwrap().unwrap();
        twin.latest(&mut b).unwrap().unwrap();
        assert_eq!(
            a.bytes(),
            b.bytes(),
            "step {step}: the emulator's pose is what is drawn"
        );
        frames.push(a.bytes().to_vec());
        clock.advance(ms(500));
    }
    assert!(
        frames[0] != frames[1] && frames[1] != frames[2],
        "the arm moves between frames"
    );
    emu.lock().unwrap().feed(b"#0P0\r"); // released: drawn at centre
    assert_eq!(emu.pulse_us(0), None);
}

#[test]
fn a_stalled_camera_gives_no_frames_then_reports_a_growing_stall() {
    let (mut cam, clock, _, mut buf) = camera();
    let h = cam.handle();
    cam.latest(&mut buf).unwrap().unwrap();
    let before = buf.bytes().to_vec();
    h.set_stalled(true);
    assert!(h.clone().is_stalled());
    assert_eq!(cam.stall_after(), Duration::from_secs(2));
    let mut last = Duration::ZERO;
    for _ in 0..19 {
        clock.advance(ms(100));
        assert_eq!(cam.latest(&mut buf).unwrap(), None);
        assert!(
            cam.since_last_frame() > last,
            "age of the newest frame grows"
        );
        last = cam.since_last_frame();
    }
    assert_eq!(last, ms(1900));
    let mut since_prev = Duration::ZERO;
    for _ in 0..3 {
        clock.advance(ms(150));
        match cam.latest(&mut buf) {
            Err(CameraError::Stalled { since, .. }) => {
                assert!(
                    since > since_prev && since > Duration::from_secs(2),
                    "{since:?}"
                );
                since_prev = since;
            }
            other => panic!("expected Stalled, got {other:?}"),
        }
    }
    assert_eq!(
        buf.bytes(),
        &before[..],
        "no frame was written while stalled"
    );
    assert_eq!(
        cam.stats(),
        CameraStats {
            frames: 1,
            dropped: 0,
            reopens: 0,
            errors: 1
        }
    );
    h.set_stalled(false);
    assert_eq!(
        cam.latest(&mut buf).unwrap(),
        None,
        "resumes at the next slot, not at once"
    );
    clock.advance(ms(34));
    let m = cam.latest(&mut buf).unwrap().unwrap();
    assert_eq!(m.sequence, 1, "no frames were captured while stalled");
    assert!(m.age < ms(34));
    assert_eq!(cam.stats().dropped, 0);
}

#[test]
fn unplug_is_an_error_until_replug_then_frames_resume() {
    let (mut cam, clock, _, mut buf) = camera();
    let h = cam.handle();
    cam.latest(&mut buf).unwrap().unwrap();
    h.unplug();
    for _ in 0..3 {
        clock.advance(ms(50));
        let e = cam.latest(&mut buf).unwrap_err();
        assert!(
            matches!(e, CameraError::Lost { .. }) && e.to_string().contains("sim-camera"),
            "{e}"
        );
    }
    h.replug();
    let m = cam
        .latest(&mut buf)
        .unwrap()
        .expect("a frame right after the re-plug");
    assert_eq!((m.sequence, m.age), (1, ms(0)));
    clock.advance(ms(34));
    assert_eq!(cam.latest(&mut buf).unwrap().unwrap().sequence, 2);
    assert_eq!(
        cam.stats(),
        CameraStats {
            frames: 3,
            dropped: 0,
            reopens: 1,
            errors: 1
        }
    );

    h.unplug();
    cam.stop();
    assert!(
        matches!(cam.start(), Err(CameraError::Open { .. })),
        "cannot start while unplugged"
    );
    assert!(
        matches!(cam.latest(&mut buf), Err(CameraError::Lost { .. })),
        "stopped"
    );
    h.replug();
    cam.start().unwrap();
    assert!(cam.latest(&mut buf).unwrap().is_some());
}

#[test]
fn formats_buffers_and_errors() {
    let board = board();
    let clock: Arc<dyn Clock> = Arc::new(SteppedClock::new());
    let src = || Box::new(Arc::new(Mutex::new([None; CHANNELS]))) as Box<dyn PulseSource>;
    let mut cfg = board.camera.clone();
    cfg.format = PixelFormat::Mjpeg;
    let e = SimCamera::new(&cfg, &board.arm, Scene::default(), clock.clone(), src())
        .err()
        .unwrap();
    assert!(matches!(e, CameraError::Negotiation { .. }), "{e}");

    cfg.format = PixelFormat::Rgb24;
    (cfg.width, cfg.height) = (320, 240);
    let mut cam = SimCamera::new(&cfg, &board.arm, Scene::default(), clock.clone(), src()).unwrap();
    assert_eq!(cam.name(), "sim-camera");
    assert!(
        matches!(
            cam.latest(&mut FrameBuf::with_capacity(1)),
            Err(CameraError::Lost { .. })
        ),
        "not started"
    );
    cam.start().unwrap();
    assert_eq!(cam.max_frame_bytes(), 320 * 240 * 3);
    let mut small = FrameBuf::with_capacity(1000);
    assert!(matches!(
        cam.latest(&mut small),
        Err(CameraError::Frame(
            armpilot::frame::FrameError::TooLarge { .. }
        ))
    ));
    assert_eq!(cam.stats().errors, 1);
    let mut buf = FrameBuf::with_capacity(cam.max_frame_bytes());
    let m = cam
        .latest(&mut buf)
        .unwrap()
        .expect("the failed frame is still there");
    assert_eq!(
        (m.sequence, m.format, buf.bytes().len()),
        (0, PixelFormat::Rgb24, 320 * 240 * 3)
    );
    let img = armpilot::frame::convert::to_rgb_image(&buf).unwrap();
    assert_eq!(img.dimensions(), (320, 240));
}
