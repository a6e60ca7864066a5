use super::*;
use crate::frame::FrameMeta;
use crate::model::manifest::Layout;
use std::time::Duration;

fn spec(w: usize, h: usize, order: ChannelOrder, mean: [f32; 3], std: [f32; 3]) -> ImageSpec {
    ImageSpec {
        width: w,
        height: h,
        channel_order: order,
        layout: Layout::Nchw,
        mean,
        std,
        crop: [0.0, 0.0, 1.0, 1.0],
    }
}

fn half() -> ImageSpec {
    spec(8, 6, ChannelOrder::Rgb, [0.5; 3], [0.5; 3])
}

fn frame(bytes: &[u8], w: u32, h: u32, format: PixelFormat) -> FrameBuf {
    let mut f = FrameBuf::with_capacity(bytes.len().max(1));
    f.fill(
        bytes,
        FrameMeta {
            sequence: 1,
            age: Duration::ZERO,
            width: w,
            height: h,
            format,
        },
    )
    .unwrap();
    f
}

fn yuyv_const(w: u32, h: u32, y: u8, u: u8, v: u8) -> FrameBuf {
    frame(
        &[y, u, y, v].repeat((w * h / 2) as usize),
        w,
        h,
        PixelFormat::Yuyv,
    )
}

/// Channel means of a CHW output.
fn plane_means(out: &[f32]) -> [f32; 3] {
    let n = out.len() / 3;
    [0, 1, 2].map(|c| out[c * n..(c + 1) * n].iter().sum::<f32>() / n as f32)
}

fn all_near(out: &[f32], want: [f32; 3], tol: f32) {
    let n = out.len() / 3;
    for c in 0..3 {
        for (i, v) in out[c * n..(c + 1) * n].iter().enumerate() {
            assert!(
                (v - want[c]).abs() <= tol,
                "channel {c} pixel {i}: {v}, want {}",
                want[c]
            );
        }
    }
}

#[test]
fn yuyv_white_black_and_primaries() {
    let mut p = Preprocessor::new(&half(), None, 64, 48).unwrap();
    let mut out = vec![0.0; p.output_len()];
    // (pixel/255 - 0.5)/0.5: 255 → 1, 0 → -1; ±2 codes is ±0.016.
    let tol = 2.0 / 127.5;
    p.run(&yuyv_const(64, 48, 235, 128, 128), &mut out).unwrap();
    all_near(&out, [1.0; 3], 1e-6);
    p.run(&yuyv_const(64, 48, 16, 128, 128), &mut out).unwrap();
    all_near(&out, [-1.0; 3], 1e-6);
    p.run(&yuyv_const(64, 48, 81, 90, 240), &mut out).unwrap();
    all_near(&out, [1.0, -1.0, -1.0], tol);
    p.run(&yuyv_const(64, 48, 145, 54, 34), &mut out).unwrap();
    all_near(&out, [-1.0, 1.0, -1.0], tol);
    p.run(&yuyv_const(64, 48, 41, 240, 110), &mut out).unwrap();
    all_near(&out, [-1.0, -1.0, 1.0], tol);
}

#[test]
fn bgr_order_swaps_planes() {
    let s = spec(8, 6, ChannelOrder::Bgr, [0.5; 3], [0.5; 3]);
    let mut p = Preprocessor::new(&s, None, 64, 48).unwrap();
    let mut out = vec![0.0; p.output_len()];
    p.run(&yuyv_const(64, 48, 81, 90, 240), &mut out).unwrap();
    all_near(&out, [-1.0, -1.0, 1.0], 2.0 / 127.5); // red lands in the last plane
}

#[test]
fn normalisation_uses_per_channel_mean_and_std() {
    let (mean, std) = ([0.485, 0.456, 0.406], [0.229, 0.224, 0.225]);
    let mut p = Preprocessor::new(&spec(4, 4, ChannelOrder::Rgb, mean, std), None, 16, 16).unwrap();
    let mut out = vec![0.0; p.output_len()];
    p.run(
        &frame(&[51, 102, 204].repeat(256), 16, 16, PixelFormat::Rgb24),
        &mut out,
    )
    .unwrap();
    let want = [0, 1, 2].map(|c| ([51.0, 102.0, 204.0][c] / 255.0 - mean[c]) / std[c]);
    all_near(&out, want, 1e-4);
    assert!((want[0] - (-1.2437)).abs() < 1e-3, "{want:?}");
}

#[test]
fn crop_then_area_average() {
    // R = x, G = y: the average over each output's box is known exactly.
    let (w, h) = (64u32, 64u32);
    let mut bytes = Vec::new();
    for y in 0..h {
        for x in 0..w {
            bytes.extend([x as u8, y as u8, 7]);
        }
    }
    let s = spec(8, 8, ChannelOrder::Rgb, [0.0; 3], [1.0; 3]);
    let mut p = Preprocessor::new(&s, Some([0.25, 0.5, 0.75, 1.0]), w, h).unwrap();
    assert_eq!(p.crop(), [0.25, 0.5, 0.75, 1.0]);
    let mut out = vec![0.0; p.output_len()];
    p.run(&frame(&bytes, w, h, PixelFormat::Rgb24), &mut out)
        .unwrap();
    for oy in 0..8 {
        for ox in 0..8 {
            let r = out[oy * 8 + ox] * 255.0;
            let g = out[64 + oy * 8 + ox] * 255.0;
            let b = out[128 + oy * 8 + ox] * 255.0;
            // x ∈ 16 + 4·ox ..= 16 + 4·ox + 3, y ∈ 32 + 4·oy ..= +3.
            assert!(
                (r - (17.5 + 4.0 * ox as f32)).abs() < 0.01,
                "r at {ox},{oy}: {r}"
            );
            assert!(
                (g - (33.5 + 4.0 * oy as f32)).abs() < 0.01,
                "g at {ox},{oy}: {g}"
            );
            assert!((b - 7.0).abs() < 0.01, "b: {b}");
        }
    }
}

#[test]
fn area_average_keeps_the_mean_at_fractional_ratios() {
    // 640×480 → 128×128 is 5 × 3.75 source pixels per output: fractional rows.
    let (w, h) = (640u32, 480u32);
    let mut seed = 12345u32;
    let bytes: Vec<u8> = (0..w * h * 3)
        .map(|_| {
            seed = seed.wrapping_mul(1_103_515_245).wrapping_add(12345);
            (seed >> 24) as u8
        })
        .collect();
    let src_mean = [0, 1, 2].map(|c| {
        bytes
            .iter()
            .skip(c)
            .step_by(3)
            .map(|b| *b as f64)
            .sum::<f64>()
            / (w * h) as f64
    });
    let s = spec(128, 128, ChannelOrder::Rgb, [0.0; 3], [1.0; 3]);
    let mut p = Preprocessor::new(&s, None, w, h).unwrap();
    let mut out = vec![0.0; p.output_len()];
    p.run(&frame(&bytes, w, h, PixelFormat::Rgb24), &mut out)
        .unwrap();
    let m = plane_means(&out);
    for c in 0..3 {
        assert!(
            (m[c] as f64 * 255.0 - src_mean[c]).abs() < 0.05,
            "channel {c}: {} vs {}",
            m[c] * 255.0,
            src_mean[c]
        );
    }
    // And each output is a box average, not a point sample: noise is strongly reduced.
    let var = out[..128 * 128]
        .iter()
        .map(|v| (v * 255.0 - src_mean[0] as f32).powi(2))
        .sum::<f32>()
        / 16384.0;
    assert!(
        var.sqrt() < 25.0,
        "std of outputs {} (a point sample would give ~74)",
        var.sqrt()
    );
}

#[test]
fn mjpeg_frames_are_decoded_then_resized() {
    let img = image::RgbImage::from_fn(64, 48, |x, _| {
        if x < 32 {
            image::Rgb([255, 0, 0])
        } else {
            image::Rgb([0, 0, 255])
        }
    });
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
        .encode_image(&img)
        .unwrap();
    let mut p = Preprocessor::new(&half(), None, 64, 48).unwrap();
    let mut out = vec![0.0; p.output_len()];
    p.run(&frame(&jpeg, 64, 48, PixelFormat::Mjpeg), &mut out)
        .unwrap();
    let px = |c: usize, x: usize, y: usize| out[c * 48 + y * 8 + x];
    assert!(
        px(0, 1, 3) > 0.8 && px(2, 1, 3) < -0.8,
        "left red: {} {}",
        px(0, 1, 3),
        px(2, 1, 3)
    );
    assert!(
        px(2, 6, 3) > 0.8 && px(0, 6, 3) < -0.8,
        "right blue: {} {}",
        px(2, 6, 3),
        px(0, 6, 3)
    );
    let mut q = Preprocessor::new(&half(), None, 640, 480).unwrap();
    let e = q
        .run(
            &frame(&jpeg, 640, 480, PixelFormat::Mjpeg),
            &mut vec![0.0; 144],
        )
        .unwrap_err();
    assert!(
        matches!(e, ImageError::Frame(FrameError::Decode { .. }))
            && e.to_string().contains("64x48"),
        "{e}"
    );
}

#[test]
fn an_odd_width_yuyv_frame_is_an_error_not_a_panic() {
    let mut p = Preprocessor::new(&half(), None, 63, 48).unwrap();
    let mut out = vec![0.0; p.output_len()];
    let odd = frame(&vec![16; 63 * 48 * 2], 63, 48, PixelFormat::Yuyv);
    let e = p.run(&odd, &mut out).unwrap_err();
    assert!(
        matches!(e, ImageError::OddYuyvWidth { width: 63 }) && e.to_string().contains("even"),
        "{e}"
    );
}

#[test]
fn bad_frames_are_errors_not_panics() {
    let mut p = Preprocessor::new(&half(), None, 64, 48).unwrap();
    let mut out = vec![0.0; p.output_len()];
    let short = frame(&vec![16; 64 * 48 * 2 - 1], 64, 48, PixelFormat::Yuyv);
    let e = p.run(&short, &mut out).unwrap_err();
    assert!(
        matches!(
            e,
            ImageError::Frame(FrameError::Short {
                need: 6144,
                got: 6143,
                ..
            })
        ),
        "{e}"
    );
    let short_rgb = frame(&vec![16; 64 * 48 * 2], 64, 48, PixelFormat::Rgb24);
    assert!(matches!(
        p.run(&short_rgb, &mut out),
        Err(ImageError::Frame(FrameError::Short { need: 9216, .. }))
    ));
    let other = yuyv_const(32, 48, 16, 128, 128);
    assert!(
        p.run(&other, &mut out)
            .unwrap_err()
            .to_string()
            .contains("32x48")
    );
    assert!(p.run(&FrameBuf::with_capacity(10), &mut out).is_err());
    assert!(
        p.run(&yuyv_const(64, 48, 16, 128, 128), &mut out[1..])
            .is_err()
    );
    let garbage = frame(&[0xff, 0xd8, 1, 2, 3], 64, 48, PixelFormat::Mjpeg);
    assert!(matches!(
        p.run(&garbage, &mut out),
        Err(ImageError::Frame(FrameError::Decode { .. }))
    ));
}

#[test]
fn setup_is_checked() {
    assert!(Preprocessor::new(&half(), Some([0.5, 0.0, 0.5, 1.0]), 64, 48).is_err());
    assert!(Preprocessor::new(&half(), Some([0.0, 0.0, 1.1, 1.0]), 64, 48).is_err());
    assert!(Preprocessor::new(&half(), None, 0, 48).is_err());
    assert!(
        Preprocessor::new(
            &spec(8, 6, ChannelOrder::Rgb, [0.5; 3], [0.0; 3]),
            None,
            64,
            48
        )
        .is_err()
    );
    // A crop narrower than the output upsamples and still fills every pixel.
    let mut p = Preprocessor::new(&half(), Some([0.5, 0.5, 0.52, 0.52]), 64, 48).unwrap();
    let mut out = vec![9.0; p.output_len()];
    p.run(&yuyv_const(64, 48, 235, 128, 128), &mut out).unwrap();
    all_near(&out, [1.0; 3], 1e-6);
}

#[test]
fn the_rgb_picture_is_the_network_input_before_normalisation() {
    // A gradient RGB24 frame, a BGR model with its own mean/std: run_rgb gives R G B
    // bytes, HWC, that normalise to what run gives (within rounding to a byte).
    let (w, h) = (40u32, 30u32);
    let bytes: Vec<u8> = (0..w * h)
        .flat_map(|i| {
            let (x, y) = (i % w, i / w);
            [(x * 6) as u8, (y * 8) as u8, ((x + y) * 3) as u8]
        })
        .collect();
    let f = frame(&bytes, w, h, PixelFormat::Rgb24);
    let s = spec(16, 12, ChannelOrder::Bgr, [0.4, 0.5, 0.6], [0.2, 0.25, 0.3]);
    let mut p = Preprocessor::new(&s, None, w, h).unwrap();
    let mut net = vec![0.0; p.output_len()];
    let mut rgb = vec![0u8; p.output_len()];
    p.run(&f, &mut net).unwrap();
    p.run_rgb(&f, &mut rgb).unwrap();
    let plane = 16 * 12;
    for i in 0..plane {
        for c in 0..3 {
            // Output channel c of a BGR model is RGB component 2 - c.
            let k = 2 - c;
            let from_rgb = (rgb[3 * i + k] as f32 / 255.0 - s.mean[c]) / s.std[c];
            let d = (from_rgb - net[c * plane + i]).abs();
            assert!(
                d <= 0.5 / 255.0 / s.std[c] + 1e-5,
                "pixel {i} channel {c}: {d}"
            );
        }
    }
    assert!(rgb.iter().any(|v| *v > 100), "not all dark");
    let mut short = vec![0u8; 10];
    assert!(matches!(
        p.run_rgb(&f, &mut short),
        Err(ImageError::Output { got: 10, .. })
    ));
}

/// A smooth 640×480 scene (gradients and soft blobs, in the RGB cube) as YUYV, with its
/// pixels converted to RGB one by one the way the old path did (integer BT.601 tables).
fn natural_yuyv_and_per_pixel_rgb(saturated: bool) -> (Vec<u8>, Vec<u8>) {
    let (w, h) = (640usize, 480usize);
    let mut rgb = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let (fx, fy) = (x as f32 / w as f32, y as f32 / h as f32);
            let blob = (-((fx - 0.4).powi(2) + (fy - 0.6).powi(2)) * 30.0).exp();
            let mut p = [
                40.0 + 150.0 * fx + 60.0 * blob,
                60.0 + 120.0 * fy,
                90.0 + 80.0 * (6.0 * fx).sin() * (4.0 * fy).cos(),
            ];
            if saturated && fx > 0.5 {
                // Vivid colours changing from pixel to pixel: a pair shares its chroma, so
                // the per-pixel conversion clamps out-of-gamut pixels here.
                p = if x % 2 == 0 {
                    [250.0, 10.0, 10.0]
                } else {
                    [10.0, 10.0, 240.0 * fy]
                };
            }
            for c in 0..3 {
                rgb[(y * w + x) * 3 + c] = p[c].clamp(0.0, 255.0) as u8;
            }
        }
    }
    // RGB → YUYV (BT.601 limited range, chroma of the pair's first pixel).
    let mut yuyv = vec![0u8; w * h * 2];
    for i in 0..w * h {
        let [r, g, b] = [0, 1, 2].map(|c| rgb[3 * i + c] as f32);
        let yv = 16.0 + (65.481 * r + 128.553 * g + 24.966 * b) / 255.0;
        yuyv[2 * i] = yv.round() as u8;
        if i % 2 == 0 {
            let u = 128.0 + (-37.797 * r - 74.203 * g + 112.0 * b) / 255.0;
            let v = 128.0 + (112.0 * r - 93.786 * g - 18.214 * b) / 255.0;
            yuyv[2 * i + 1] = u.round().clamp(16.0, 240.0) as u8;
            yuyv[2 * i + 3] = v.round().clamp(16.0, 240.0) as u8;
        }
    }
    let t = crate::frame::convert::YuvTables::new();
    let mut per_pixel = vec![0u8; w * h * 3];
    for y in 0..h {
        let row = &yuyv[y * w * 2..(y + 1) * w * 2];
        for x in 0..w {
            per_pixel[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&t.yuyv_at(row, x));
        }
    }
    (yuyv, per_pixel)
}

#[test]
fn yuyv_averaged_before_conversion_is_the_per_pixel_conversion_averaged() {
    // The fast path (average Y, U, V, convert 128×128 pixels) against converting all
    // 640×480 pixels first and then averaging the RGB frame (the RGB24 path). Measured:
    // natural content max 0.57 / mean 0.18 codes (the integer tables' rounding); vivid
    // colours alternating pixel by pixel max 17.4 / mean 1.7 codes, where the per-pixel
    // conversion clamps the out-of-gamut colours that a pair's shared chroma gives.
    let s = spec(128, 128, ChannelOrder::Rgb, [0.0; 3], [1.0; 3]);
    let mut p = Preprocessor::new(&s, Some([0.05, 0.0, 0.95, 0.9]), 640, 480).unwrap();
    let (mut fast, mut slow) = (vec![0.0; p.output_len()], vec![0.0; p.output_len()]);
    for (saturated, max_codes, mean_codes) in [(false, 1.0, 0.25), (true, 24.0, 2.5)] {
        let (yuyv, rgb) = natural_yuyv_and_per_pixel_rgb(saturated);
        p.run(&frame(&yuyv, 640, 480, PixelFormat::Yuyv), &mut fast)
            .unwrap();
        p.run(&frame(&rgb, 640, 480, PixelFormat::Rgb24), &mut slow)
            .unwrap();
        let d: Vec<f32> = fast
            .iter()
            .zip(&slow)
            .map(|(a, b)| (a - b).abs() * 255.0)
            .collect();
        let max = d.iter().cloned().fold(0.0, f32::max);
        let mean = d.iter().sum::<f32>() / d.len() as f32;
        assert!(
            max <= max_codes && mean <= mean_codes,
            "saturated {saturated}: max {max} codes, mean {mean} codes"
        );
    }
}
