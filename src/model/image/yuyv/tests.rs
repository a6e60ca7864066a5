//! The fast path's sums are exact: the padded, pair-merged tap tables and the AVX2 build
//! give the same accumulators, bit for bit, as one tap per pixel read the plain way.

use super::super::Taps;
use super::*;
use crate::rng::Rng;

/// The straightforward form the fast path replaces: every pixel's own tap, Y from its
/// column, U and V from its pair's, nothing padded or merged, no target features.
fn per_pixel_taps(bytes: &[u8], src_w: usize, xt: &Taps, yt: &Taps, out_h: usize) -> Vec<u32> {
    let (b0, b1) = byte_range(xt);
    let out_w = xt.start.len() - 1;
    let mut out = Vec::with_capacity(out_w * out_h * 3);
    for oy in 0..out_h {
        let mut cols = vec![0u32; b1 - b0];
        for (sy, wy) in yt.of(oy) {
            for (c, v) in cols.iter_mut().zip(&bytes[sy * src_w * 2 + b0..]) {
                *c += wy * u32::from(*v);
            }
        }
        let cols: Vec<u32> = cols.iter().map(|c| (c + 8) >> H_SHIFT).collect();
        for ox in 0..out_w {
            let (mut y, mut u, mut v) = (0, 0, 0);
            for (x, w) in xt.of(ox) {
                let pair = (x & !1) * 2 - b0;
                y += w * cols[2 * x - b0];
                u += w * cols[pair + 1];
                v += w * cols[pair + 3];
            }
            let mut rgb = [0u32; 3];
            convert(y, u, v, &mut rgb);
            out.extend_from_slice(&rgb);
        }
    }
    out
}

fn collect(run: impl FnOnce(&mut dyn FnMut(usize, &[u32]))) -> Vec<u32> {
    let mut out = Vec::new();
    run(&mut |_, row: &[u32]| out.extend_from_slice(row));
    out
}

#[test]
fn merged_padded_and_avx2_taps_sum_exactly_as_one_tap_per_pixel() {
    #[cfg(target_arch = "x86_64")]
    if !std::arch::is_x86_feature_detected!("avx2") {
        eprintln!("no AVX2 on this CPU: the dispatched path is the plain one here");
    }
    let mut rng = Rng::new(7);
    // (source, output, crop in pixels): the camera's 5 × 3.75, fractional ratios, an odd
    // crop start (a pair split between two outputs), and upscaling.
    let cases = [
        ((640, 480), (128, 128), (0.0, 0.0, 640.0, 480.0)),
        ((640, 480), (128, 128), (32.0, 0.0, 608.0, 432.0)),
        ((96, 64), (40, 24), (9.6, 3.2, 89.3, 57.6)),
        ((64, 48), (30, 20), (1.0, 0.0, 63.0, 47.0)),
        ((32, 16), (48, 20), (3.0, 2.0, 21.0, 14.0)),
    ];
    for ((sw, sh), (ow, oh), (x0, y0, x1, y1)) in cases {
        let bytes: Vec<u8> = (0..sw * sh * 2)
            .map(|_| (rng.next_u64() % 256) as u8)
            .collect();
        let xt = Taps::new(x0, x1, ow, sw);
        let yt = Taps::new(y0, y1, oh, sh);
        let range = byte_range(&xt);
        let taps = ColumnTaps::new(&xt, range.0);
        let want = per_pixel_taps(&bytes, sw, &xt, &yt, oh);
        let (mut cols, mut acc) = (vec![0; range.1 - range.0], vec![0; ow * 3]);
        let mut run = |plain: bool| {
            let y = Yuyv {
                bytes: &bytes,
                src_w: sw,
                taps: &taps,
                yt: &yt,
                range,
                cols: &mut cols,
                acc: &mut acc,
            };
            collect(|e| {
                if plain {
                    y.run_rows(oh, e)
                } else {
                    y.run(oh, e)
                }
            })
        };
        let (dispatched, plain) = (run(false), run(true));
        assert_eq!(dispatched.len(), ow * oh * 3, "{sw}x{sh} -> {ow}x{oh}");
        assert!(
            dispatched == want,
            "{sw}x{sh} -> {ow}x{oh}: dispatched path differs"
        );
        assert!(plain == want, "{sw}x{sh} -> {ow}x{oh}: plain path differs");
    }
}
