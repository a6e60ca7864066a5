//! The YUYV fast path: area-average in the camera's own colour space, convert only the
//! network's pixels.
//!
//! BT.601 is linear in Y, U and V, so the average of the converted pixels is the
//! conversion of the averaged Y, U and V, except where a pixel's colour lies outside the
//! RGB cube and the per-pixel conversion clamps it: measured (`image/tests.rs`) 0.6 codes at most
//! on a natural picture, up to 17 where vivid colours alternate pixel by pixel (a pair's
//! shared chroma puts one of them outside the cube). So the
//! frame is averaged byte column by byte column first — each source row of the crop once
//! per output row it falls in, a loop the compiler vectorises — then horizontally, and
//! only the `out_w × out_h` results are converted.
//!
//! The horizontal taps are built once ([`ColumnTaps`]) in byte columns: a pixel's Y, and
//! one tap per pixel *pair* for U and V with the pair's two weights summed (the same
//! integer sums as a tap per pixel, with half the chroma reads), every output pixel padded
//! to the same tap count with zero weights so the loop has no per-pixel table lookups.
//! On x86-64 the whole pass is also compiled for AVX2 and chosen at run time when the CPU
//! has it (8-lane vertical sums; the baseline build has no 32-bit SIMD multiply); on
//! aarch64 NEON is the baseline. Both give the same bits (`yuyv/tests.rs`). Measured on
//! the 2-core x86 dev machine, 640×480 → 128×128, `armpilot bench`'s preprocess stage:
//! 0.45 ms → 0.29 ms (AVX2 alone 0.35 ms).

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

/// The horizontal taps in byte columns of the crop's YUYV row (from `b0`), `k` a pixel
/// (zero-weight padded so that every output pixel has the same count): a pixel's Y, and
/// its pair's U (V is two columns on). A pair's two pixels share one chroma tap with their
/// summed weights — the same integer sums as one tap per pixel, with fewer reads.
#[derive(Debug, Clone)]
pub(super) struct ColumnTaps {
    luma_k: usize,
    luma: Vec<(u32, u32)>,
    chroma_k: usize,
    chroma: Vec<(u32, u32)>,
}

impl ColumnTaps {
    pub(super) fn new(xt: &Taps, b0: usize) -> ColumnTaps {
        let n = xt.start.len() - 1;
        let mut l: Vec<Vec<(u32, u32)>> = Vec::with_capacity(n);
        let mut c: Vec<Vec<(u32, u32)>> = Vec::with_capacity(n);
        for ox in 0..n {
            let mut lt = Vec::new();
            let mut ct: Vec<(u32, u32)> = Vec::new();
            for (x, w) in xt.of(ox) {
                lt.push(((2 * x - b0) as u32, w));
                let u = ((x & !1) * 2 - b0 + 1) as u32;
                match ct.iter_mut().find(|t| t.0 == u) {
                    Some(t) => t.1 += w,
                    None => ct.push((u, w)),
                }
            }
            l.push(lt);
            c.push(ct);
        }
        let flat = |v: Vec<Vec<(u32, u32)>>| {
            let k = v.iter().map(Vec::len).max().unwrap_or(1).max(1);
            let mut out = Vec::with_capacity(k * v.len());
            for t in v {
                let pad = (t[0].0, 0);
                out.extend(t.iter().copied().chain(std::iter::repeat(pad)).take(k));
            }
            (k, out)
        };
        let (luma_k, luma) = flat(l);
        let (chroma_k, chroma) = flat(c);
        ColumnTaps {
            luma_k,
            luma,
            chroma_k,
            chroma,
        }
    }
}

/// Everything one frame needs, borrowed from the `Preprocessor`.
pub(super) struct Yuyv<'a> {
    pub bytes: &'a [u8],
    pub src_w: usize,
    pub taps: &'a ColumnTaps,
    pub yt: &'a Taps,
    pub range: (usize, usize),
    /// `b1 - b0` column sums.
    pub cols: &'a mut [u32],
    /// One output row of RGB accumulators (`out_w * 3`, [`ACC_PER_CODE`] per code).
    pub acc: &'a mut [u32],
}

impl Yuyv<'_> {
    /// Every output row, as RGB accumulators, to `emit(oy, acc)`.
    pub fn run(self, out_h: usize, emit: impl FnMut(usize, &[u32])) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above); the function is otherwise safe.
            return unsafe { self.run_avx2(out_h, emit) };
        }
        self.run_rows(out_h, emit)
    }

    /// [`run_rows`](Self::run_rows) compiled for AVX2: the vertical sums 8 lanes wide.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn run_avx2(self, out_h: usize, emit: impl FnMut(usize, &[u32])) {
        self.run_rows(out_h, emit)
    }

    #[inline(always)]
    fn run_rows(self, out_h: usize, mut emit: impl FnMut(usize, &[u32])) {
        let (b0, b1) = self.range;
        let stride = self.src_w * 2;
        let round = 1u32 << (H_SHIFT - 1);
        let t = self.taps;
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
            let cols = &*self.cols;
            let pixels = self.acc.chunks_exact_mut(3);
            let taps = t
                .luma
                .chunks_exact(t.luma_k)
                .zip(t.chroma.chunks_exact(t.chroma_k));
            for (rgb, (lt, ct)) in pixels.zip(taps) {
                let y: u32 = lt.iter().map(|&(i, w)| w * cols[i as usize]).sum();
                let (mut u, mut v) = (0u32, 0u32);
                for &(i, w) in ct {
                    u += w * cols[i as usize];
                    v += w * cols[i as usize + 2];
                }
                convert(y, u, v, rgb);
            }
            emit(oy, self.acc);
        }
    }
}

/// BT.601 (limited range) of averaged Y, U, V accumulators into RGB accumulators.
#[inline(always)]
fn convert(y: u32, u: u32, v: u32, rgb: &mut [u32]) {
    let inv = 1.0 / ACC_PER_CODE;
    let c = Y_GAIN * (y as f32 * inv - 16.0);
    let d = u as f32 * inv - 128.0;
    let e = v as f32 * inv - 128.0;
    let px = [c + RV * e, c - GU * d - GV * e, c + BU * d];
    for (a, p) in rgb.iter_mut().zip(px) {
        *a = (p.clamp(0.0, 255.0) * ACC_PER_CODE) as u32;
    }
}

#[cfg(test)]
mod tests;
