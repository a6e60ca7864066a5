//! What a simulated camera frame allocates (a counting global allocator): only
//! tiny-skia's per-fill scratch, a bounded number of times per frame — nothing that grows
//! with the frame size, and nothing from the background, the packing or the camera.

use armpilot::alloc_probe::{AllocCounts, CountingAlloc};
use armpilot::board::BoardConfig;
use armpilot::camera::{Camera, FrameBuf};
use armpilot::clock::SteppedClock;
use armpilot::servo::CHANNELS;
use armpilot::sim::SimCamera;
use armpilot::sim::draw::{Canvas, rgb};
use armpilot::sim::scene::Scene;
use armpilot::sim::yuv::{Look, Packer};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tiny_skia::Pixmap;

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

#[test]
fn a_frame_allocates_only_tiny_skias_fill_scratch() {
    let board = BoardConfig::parse(include_str!("../board/sim.toml"), "board/sim.toml").unwrap();
    let clock = SteppedClock::new();
    let table = Arc::new(Mutex::new([None; CHANNELS]));
    let mut cam = SimCamera::new(
        &board.camera,
        &board.arm,
        Scene::default(),
        Arc::new(clock.clone()),
        Box::new(table.clone()),
    )
    .unwrap();
    cam.start().unwrap();
    let mut buf = FrameBuf::with_capacity(cam.max_frame_bytes());
    cam.latest(&mut buf).unwrap().unwrap(); // draws and caches the background
    let frames = 20u64;
    let before = AllocCounts::now();
    for i in 0..frames {
        table.lock().unwrap()[0] = Some(1000.0 + 50.0 * i as f32);
        clock.advance(Duration::from_millis(34));
        cam.latest(&mut buf).unwrap().unwrap();
    }
    let per_frame = AllocCounts::now().since(before).ours as f64 / frames as f64;

    // What one tiny-skia fill allocates (its edge list and anti-aliasing runs), through
    // the same reused-builder canvas the renderer uses.
    let mut pixmap = Pixmap::new(640, 480).unwrap();
    let mut pb = None;
    let mut cv = Canvas::new(&mut pixmap, &mut pb);
    cv.capsule((100.0, 100.0), 10.0, (300.0, 200.0), 8.0, rgb(40, 40, 40)); // warm-up
    let before = AllocCounts::now();
    for i in 0..10 {
        cv.capsule(
            (100.0, 100.0 + i as f32),
            10.0,
            (300.0, 200.0),
            8.0,
            rgb(40, 40, 40),
        );
        cv.circle((200.0, 300.0), 17.0, rgb(20, 20, 20));
    }
    let per_fill = AllocCounts::now().since(before).ours as f64 / 20.0;

    // Packing the frame allocates nothing.
    let packer = Packer::new(640, 480, Look::WEBCAM);
    let mut out = vec![0u8; 640 * 480 * 2];
    let before = AllocCounts::now();
    packer.pack_yuyv(pixmap.data(), 3, &mut out);
    assert_eq!(
        AllocCounts::now().since(before).ours,
        0,
        "YUYV packing allocated"
    );

    println!("allocations: {per_frame} per frame, {per_fill} per tiny-skia fill");
    assert!((1.0..=5.0).contains(&per_fill), "{per_fill} per fill");
    // The arm is 22 fills (shadow, 4 for the turntable, 6 capsules, 3 bracket edges,
    // 6 joint discs, 2 fingertips); anything beyond that would be ours.
    assert!(
        per_frame <= 22.0 * per_fill + 0.5,
        "{per_frame} allocations per frame, {per_fill} per fill"
    );
}
