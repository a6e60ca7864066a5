//! The YUYV fast path: area-average in the camera's own colour space, convert only the
//! network's pixels.
//!
//! BT.601 is linear in Y, U and V, so the average of the converted pixels is the
//! conversion of the averaged Y, U and V, except where a pixel's colour lies outside the
//! RGB cube and the per-pixel conversion clamps it: measured (`tests.rs`) 0.6 codes at most
//! on a natural picture, up to 17 where vivid colours alternate pixel by pixel (a pair's
//! shared chroma puts one of them outside the cube). So the
//! frame is averaged byte column by byte column first — each source row of the crop once
//! per output row it falls in, a loop the compiler vectorises — then horizontally with the
//! same tap table as the other formats (a pixel's U and V are its pair's), and only the
//! `out_w × out_h` results are converted. Measured in `armpilot bench`: the preprocessing
//! line.

use super::{ACC_PER_CODE, H_SHIFT, Taps};

/// BT.601 limited range: Y 16..=235 and U, V 16..=240 to full-range RGB (Kr 0.299,
/// Kb 0.114). Exact, so that white (235) is 255 and black (16) is 0.
const Y_GAIN: f32 = 255.0 / 219.0;
const RV: f32 = 1.402 * 255.0 / 224.0;
const GU: f32 = 2.0 * 0.114 * 0.886 / 0.587 * 255.0 / 224.0;
const GV: f32 = 2.0 * 0.299 * 0.701 / 0.587 * 255.0 / 224.0;
const BU: f32 = 1.772 * 255.0 / 224.0;

/// Byte columns `[b0, b1)` of a YUYV row that the taps `xt` read (whole pixel pairs).
pub(super) fn byte_range(xt: &Taps) -> (usize, usize) {
    let lo = xt.src.iter().copied().min().unwrap_or(0) as usize;
    let hi = xt.src.iter().copied().max().unwrap_or(0) as usize;
    ((lo & !1) * 2, (hi & !1) * 2 + 4)
}

/// Everything one frame needs, borrowed from the `Preprocessor`.
pub(super) struct Yuyv<'a> {
    pub bytes: &'a [u8],
    pub src_w: usize,
    pub xt: &'a Taps,
    pub yt: &'a Taps,
    pub range: (usize, usize),
    /// `b1 - b0` column sums.
    pub cols: &'a mut [u32],
    /// One output row of RGB accumulators (`out_w * 3`, [`ACC_PER_CODE`] per code).
    pub acc: &'a mut [u32],
}

impl Yuyv<'_> {
    /// Every output row, as RGB accumulators, to `emit(oy, acc)`.
    pub fn run(self, out_h: usize, mut emit: impl FnMut(usize, &[u32])) {
        let (b0, b1) = self.range;
        let stride = self.src_w * 2;
        let round = 1u32 << (H_SHIFT - 1);
        let inv = 1.0 / ACC_PER_CODE;
        for oy in 0..out_h {
            // Vertical: the tap-weighted sum of the rows, per byte column (units: ONE per code).
            self.cols.fill(0);
            for (sy, wy) in self.yt.of(oy) {
                let line = &self.bytes[sy * stride + b0..sy * stride + b1];
                for (c, &v) in self.cols.iter_mut().zip(line) {
                    *c += wy * u32::from(v);
                }
            }
            for c in self.cols.iter_mut() {
                *c = (*c + round) >> H_SHIFT;
            }
            // Horizontal, then BT.601 (limited range).
            for (ox, rgb) in self.acc.chunks_exact_mut(3).enumerate() {
                let (mut y, mut u, mut v) = (0u32, 0u32, 0u32);
                for (x, w) in self.xt.of(ox) {
                    let pair = (x & !1) * 2 - b0;
                    y += w * self.cols[2 * x - b0];
                    u += w * self.cols[pair + 1];
                    v += w * self.cols[pair + 3];
                }
                let c = Y_GAIN * (y as f32 * inv - 16.0);
                let d = u as f32 * inv - 128.0;
                let e = v as f32 * inv - 128.0;
                let px = [c + RV * e, c - GU * d - GV * e, c + BU * d];
                for (a, p) in rgb.iter_mut().zip(px) {
                    *a = (p.clamp(0.0, 255.0) * ACC_PER_CODE) as u32;
                }
            }
            emit(oy, self.acc);
        }
    }
}
