//! The preprocessor allocates nothing per frame for YUYV and RGB24 (a counting global
//! allocator, per thread), and what a frame costs (printed; `--nocapture` to see it).

use armpilot::camera::{FrameBuf, FrameMeta, PixelFormat};
use armpilot::model::image::Preprocessor;
use armpilot::model::manifest::Manifest;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::{Duration, Instant};

struct Counting;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static A: Counting = Counting;

fn allocs() -> u64 {
    ALLOCS.with(|c| c.get())
}

fn spec() -> armpilot::model::manifest::ImageSpec {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/seeded/manifest.toml"
    ))
    .unwrap();
    Manifest::parse(&text).unwrap().image
}

fn frame(format: PixelFormat, bytes: &[u8]) -> FrameBuf {
    let mut f = FrameBuf::with_capacity(640 * 480 * 3);
    f.fill(
        bytes,
        FrameMeta {
            sequence: 0,
            age: Duration::ZERO,
            width: 640,
            height: 480,
            format,
        },
    )
    .unwrap();
    f
}

/// Allocations and mean time of `n` runs (after one warm-up run).
fn measure(p: &mut Preprocessor, f: &FrameBuf, out: &mut [f32], n: u32) -> (u64, Duration) {
    p.run(f, out).unwrap();
    let (a0, t0) = (allocs(), Instant::now());
    for _ in 0..n {
        p.run(f, out).unwrap();
    }
    (allocs() - a0, t0.elapsed() / n)
}

#[test]
fn yuyv_and_rgb24_frames_allocate_nothing() {
    let pattern = |i: usize| ((i * 7919) % 251) as u8;
    let yuyv: Vec<u8> = (0..640 * 480 * 2).map(pattern).collect();
    let rgb: Vec<u8> = (0..640 * 480 * 3).map(pattern).collect();
    let mut p = Preprocessor::new(&spec(), Some([0.1, 0.0, 0.9, 1.0]), 640, 480).unwrap();
    let mut out = vec![0.0; p.output_len()];
    let (n_yuyv, t_yuyv) = measure(&mut p, &frame(PixelFormat::Yuyv, &yuyv), &mut out, 10);
    let (n_rgb, t_rgb) = measure(&mut p, &frame(PixelFormat::Rgb24, &rgb), &mut out, 10);
    println!(
        "640x480 → 128x128: YUYV {t_yuyv:?}/frame, RGB24 {t_rgb:?}/frame (this build's profile)"
    );
    assert_eq!(n_yuyv, 0, "allocations in 10 YUYV frames");
    assert_eq!(n_rgb, 0, "allocations in 10 RGB24 frames");
    assert!(
        out.iter()
            .all(|v| v.is_finite() && (-1.0..=1.0).contains(v))
    );

    let from_rgb = out.clone();
    // MJPEG: the output buffer is ours and reused; the decoder allocates on its own.
    let img = image::RgbImage::from_raw(640, 480, rgb).unwrap();
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 85)
        .encode_image(&img)
        .unwrap();
    let mjpeg = frame(PixelFormat::Mjpeg, &jpeg);
    let (n_jpeg, t_jpeg) = measure(&mut p, &mjpeg, &mut out, 5);
    println!(
        "MJPEG ({} bytes): {t_jpeg:?}/frame, {} decoder allocations/frame",
        jpeg.len(),
        n_jpeg / 5
    );
    // The decoded, resized frame is the RGB24 one up to JPEG's loss.
    let mean_err: f32 = out
        .iter()
        .zip(&from_rgb)
        .map(|(a, b)| (a - b).abs())
        .sum::<f32>()
        / out.len() as f32;
    assert!(
        mean_err < 0.1,
        "MJPEG path differs from RGB24 by {mean_err} on average"
    );
}
