//! The image contract: raw frame → the network's input (crop → resize → RGB → normalised
//! CHW `f32`), as the manifest's `[image]` specifies it.
//!
//! This is part of the model layer: it reads [`FrameBuf`]s (`crate::frame`) and knows no
//! camera; whichever backend filled the frame (V4L2, replay, the simulator) is the same to it.
//!
//! - Crop: `[x0, y0, x1, y1]` fractions of the raw frame (the model's `image.crop`, or
//!   `camera.crop` for this camera mount).
//! - Resize: **area averaging** (an exact box filter with fractional pixel coverage). The
//!   usual case is a large downscale (640×480 → 128×128, 5 × 3.75 source pixels per
//!   output pixel), where bilinear sampling would alias; every source pixel of the crop
//!   counts once, with its share of each output pixel. Separable: each source row of the
//!   crop is averaged horizontally once (cached, rows shared by two output rows are not
//!   redone), then the rows are averaged vertically. Weights are fixed point (sum 4096).
//!   When the crop is smaller than the output (upscaling) this becomes nearest-neighbour
//!   with blended edges.
//! - Colour: straight from the source format — YUYV is averaged as Y, U and V (vertically
//!   per byte column, then horizontally) and only the averaged output pixels are converted
//!   (BT.601 limited range, the coefficients of [`crate::frame::convert`]): the same result
//!   as converting every pixel first except for out-of-gamut colours, several times faster
//!   ([`yuyv`]); RGB24 is read directly; MJPEG is first decoded into a buffer allocated here.
//! - Output: `value = (pixel/255 − mean[c]) / std[c]`, channel `c` in the model's channel
//!   order (`mean`/`std` are indexed in that order too), written CHW into the caller's
//!   buffer of `3·H·W` floats.
//!
//! Everything (tap tables, row cache, column sums, decode buffer) is allocated in
//! [`Preprocessor::new`]; [`Preprocessor::run`] allocates nothing for YUYV and RGB24.

use super::manifest::{ChannelOrder, ImageSpec};
use crate::frame::convert::{check_len, decode_jpeg_into};
use crate::frame::{CROP_EXPECTED, FrameBuf, FrameError, PixelFormat, crop_is_valid};
use thiserror::Error;

/// What the preprocessor refuses, at set-up or for a frame that does not match it.
#[derive(Debug, Error)]
pub enum ImageError {
    /// The network input size is outside what the preprocessor builds.
    #[error(
        "camera preprocessing: network input {width}x{height}: expected 1..=4096 pixels a side"
    )]
    InputSize {
        /// `image.width`.
        width: usize,
        /// `image.height`.
        height: usize,
    },
    /// A YUYV frame of odd width: its pixels come in pairs that share U and V.
    #[error(
        "camera preprocessing: a YUYV frame {width} pixels wide: expected an even width (YUYV \
         pixels come in pairs sharing U and V; set camera.width to an even size)"
    )]
    OddYuyvWidth {
        /// The frame's width.
        width: u32,
    },
    /// The camera's frame size is outside what the preprocessor builds.
    #[error("camera preprocessing: source frame {width}x{height}: expected 1..=8192 pixels a side")]
    SourceSize {
        /// `camera.width`.
        width: usize,
        /// `camera.height`.
        height: usize,
    },
    /// The crop in use (the model's, or the board's `camera.crop`) is not a valid crop.
    #[error("camera preprocessing: crop {crop:?}: expected {CROP_EXPECTED}")]
    Crop {
        /// The crop that was refused.
        crop: [f32; 4],
    },
    /// Normalisation constants that are not finite, or a zero std.
    #[error("camera preprocessing: mean {mean:?} / std {std:?}: expected finite values, std > 0")]
    Normalisation {
        /// `image.mean`.
        mean: [f32; 3],
        /// `image.std`.
        std: [f32; 3],
    },
    /// The output buffer is not `3·H·W` floats.
    #[error("camera preprocessing: output buffer holds {got} floats, need {need}")]
    Output {
        /// Floats in the buffer given.
        got: usize,
        /// Floats needed.
        need: usize,
    },
    /// A frame of another size than the preprocessor was built for.
    #[error(
        "camera preprocessing: frame is {}x{}, the preprocessor was built for {}x{}",
        .got.0, .got.1, .built.0, .built.1
    )]
    FrameSize {
        /// The frame's `(width, height)`.
        got: (u32, u32),
        /// The `(width, height)` given to [`Preprocessor::new`].
        built: (usize, usize),
    },
    /// The frame itself is short, empty or does not decode.
    #[error(transparent)]
    Frame(#[from] FrameError),
}

/// Fixed-point unit of one tap weight (weights of one output pixel sum to this).
const ONE: u32 = 4096;
/// Horizontal results are kept at 1/256 of a code value: `(sum + 8) >> 4`.
const H_SHIFT: u32 = 4;
/// Units of the final accumulator per code value: 256 · 4096.
const ACC_PER_CODE: f32 = (256 * ONE) as f32;

mod yuyv;

/// Area-averaging taps of one axis: output `i` reads `src[start[i]..start[i+1]]`.
#[derive(Debug, Clone)]
struct Taps {
    start: Vec<u32>,
    src: Vec<u32>,
    weight: Vec<u32>,
}

impl Taps {
    /// `n` outputs covering source pixels `[lo, hi)` (in pixels) of an axis `len` long.
    fn new(lo: f64, hi: f64, n: usize, len: usize) -> Taps {
        let step = (hi - lo) / n as f64;
        let mut t = Taps {
            start: Vec::with_capacity(n + 1),
            src: Vec::new(),
            weight: Vec::new(),
        };
        for i in 0..n {
            t.start.push(t.src.len() as u32);
            let (a, b) = (lo + i as f64 * step, lo + (i + 1) as f64 * step);
            let first = t.src.len();
            let j0 = (a.floor() as usize).min(len - 1);
            let j1 = (b.ceil() as usize).clamp(j0 + 1, len);
            for j in j0..j1 {
                let cover = (b.min(j as f64 + 1.0) - a.max(j as f64)).max(0.0);
                let w = (cover / step * ONE as f64).round() as u32;
                if w > 0 {
                    t.src.push(j as u32);
                    t.weight.push(w);
                }
            }
            if t.src.len() == first {
                // A sliver narrower than rounding: take the pixel it lies in.
                t.src.push(j0 as u32);
                t.weight.push(0);
            }
            // Make the weights sum to exactly ONE (rounding residue goes to the largest).
            let ws = &mut t.weight[first..];
            let sum: u32 = ws.iter().sum();
            let big = (0..ws.len()).max_by_key(|&k| ws[k]).unwrap_or(0);
            ws[big] = (ws[big] + ONE).saturating_sub(sum);
        }
        t.start.push(t.src.len() as u32);
        t
    }

    fn of(&self, i: usize) -> impl Iterator<Item = (usize, u32)> + '_ {
        let r = self.start[i] as usize..self.start[i + 1] as usize;
        self.src[r.clone()]
            .iter()
            .zip(&self.weight[r])
            .map(|(s, w)| (*s as usize, *w))
    }
}

/// Turns frames of one size into network inputs; build once, run every tick.
#[derive(Debug)]
pub struct Preprocessor {
    out_w: usize,
    out_h: usize,
    src_w: usize,
    src_h: usize,
    crop: [f32; 4],
    /// Output channel `c` is RGB component `order[c]`.
    order: [usize; 3],
    scale: [f32; 3],
    offset: [f32; 3],
    xt: Taps,
    yt: Taps,
    /// Two cached horizontal passes (`out_w*3` each) and which source row each holds.
    rows: [Vec<u32>; 2],
    row_of: [usize; 2],
    acc: Vec<u32>,
    /// MJPEG decode target, `src_w*src_h*3`.
    rgb: Vec<u8>,
    /// YUYV: the byte columns of a row the crop reads, and their vertical sums.
    yuyv_range: (usize, usize),
    yuyv_taps: yuyv::ColumnTaps,
    cols: Vec<u32>,
}

impl Preprocessor {
    /// For `src_width`×`src_height` frames and the model's `spec`; `crop_override`
    /// (the board's `camera.crop`) replaces `spec.crop` when given.
    pub fn new(
        spec: &ImageSpec,
        crop_override: Option<[f32; 4]>,
        src_width: u32,
        src_height: u32,
    ) -> Result<Preprocessor, ImageError> {
        let (out_w, out_h) = (spec.width, spec.height);
        if out_w == 0 || out_h == 0 || out_w > 4096 || out_h > 4096 {
            return Err(ImageError::InputSize {
                width: out_w,
                height: out_h,
            });
        }
        let (src_w, src_h) = (src_width as usize, src_height as usize);
        if src_w == 0 || src_h == 0 || src_w > 8192 || src_h > 8192 {
            return Err(ImageError::SourceSize {
                width: src_w,
                height: src_h,
            });
        }
        let crop = crop_override.unwrap_or(spec.crop);
        let [x0, y0, x1, y1] = crop;
        if !crop_is_valid(crop) {
            return Err(ImageError::Crop { crop });
        }
        if !spec.std.iter().all(|s| s.is_finite() && *s > 0.0)
            || !spec.mean.iter().all(|m| m.is_finite())
        {
            return Err(ImageError::Normalisation {
                mean: spec.mean,
                std: spec.std,
            });
        }
        let order = match spec.channel_order {
            ChannelOrder::Rgb => [0, 1, 2],
            ChannelOrder::Bgr => [2, 1, 0],
        };
        let scale = spec.std.map(|s| 1.0 / (255.0 * ACC_PER_CODE * s));
        let offset = [0, 1, 2].map(|c| -spec.mean[c] / spec.std[c]);
        let xt = Taps::new(
            x0 as f64 * src_w as f64,
            x1 as f64 * src_w as f64,
            out_w,
            src_w,
        );
        let yt = Taps::new(
            y0 as f64 * src_h as f64,
            y1 as f64 * src_h as f64,
            out_h,
            src_h,
        );
        let yuyv_range = yuyv::byte_range(&xt);
        Ok(Preprocessor {
            yuyv_taps: yuyv::ColumnTaps::new(&xt, yuyv_range.0),
            yuyv_range,
            cols: vec![0; yuyv_range.1 - yuyv_range.0],
            out_w,
            out_h,
            src_w,
            src_h,
            crop,
            order,
            scale,
            offset,
            xt,
            yt,
            rows: [vec![0; out_w * 3], vec![0; out_w * 3]],
            row_of: [usize::MAX; 2],
            acc: vec![0; out_w * 3],
            rgb: vec![0; src_w * src_h * 3],
        })
    }

    /// Floats [`run`](Self::run) writes: `3 * height * width`.
    pub fn output_len(&self) -> usize {
        3 * self.out_w * self.out_h
    }
    /// Network input `(width, height)`.
    pub fn output_size(&self) -> (usize, usize) {
        (self.out_w, self.out_h)
    }
    /// The crop in use (fractions of the raw frame).
    pub fn crop(&self) -> [f32; 4] {
        self.crop
    }

    /// Write the normalised CHW network input for `frame` into `out` (`output_len` floats).
    pub fn run(&mut self, frame: &FrameBuf, out: &mut [f32]) -> Result<(), ImageError> {
        if out.len() != self.output_len() {
            return Err(ImageError::Output {
                got: out.len(),
                need: self.output_len(),
            });
        }
        let (w, plane) = (self.out_w, self.out_w * self.out_h);
        let (order, scale, offset) = (self.order, self.scale, self.offset);
        self.resize(frame, |oy, acc| {
            let line = oy * w;
            for c in 0..3 {
                let (k, sc, off) = (order[c], scale[c], offset[c]);
                let dst = &mut out[c * plane + line..c * plane + line + w];
                for (ox, d) in dst.iter_mut().enumerate() {
                    *d = acc[3 * ox + k] as f32 * sc + off;
                }
            }
        })
    }

    /// The same crop and resize as [`run`](Self::run), written as 8-bit RGB, row-major
    /// HWC (`3·H·W` bytes, R G B whatever the model's channel order): the picture the
    /// network sees, before normalisation, as the recorder stores it.
    pub fn run_rgb(&mut self, frame: &FrameBuf, out: &mut [u8]) -> Result<(), ImageError> {
        if out.len() != self.output_len() {
            return Err(ImageError::Output {
                got: out.len(),
                need: self.output_len(),
            });
        }
        let w3 = self.out_w * 3;
        let half = (256 * ONE / 2) as u64;
        self.resize(frame, |oy, acc| {
            for (d, a) in out[oy * w3..(oy + 1) * w3].iter_mut().zip(acc) {
                *d = ((*a as u64 + half) / (256 * ONE) as u64).min(255) as u8;
            }
        })
    }

    /// Crop and area-average `frame`; `emit(oy, acc)` gets each output row as RGB
    /// accumulators (`out_w*3`, [`ACC_PER_CODE`] units per code value).
    fn resize(
        &mut self,
        frame: &FrameBuf,
        mut emit: impl FnMut(usize, &[u32]),
    ) -> Result<(), ImageError> {
        let meta = frame
            .meta
            .ok_or(FrameError::Empty("camera preprocessing"))?;
        if (meta.width as usize, meta.height as usize) != (self.src_w, self.src_h) {
            return Err(ImageError::FrameSize {
                got: (meta.width, meta.height),
                built: (self.src_w, self.src_h),
            });
        }
        let bytes = frame.bytes();
        check_len(&meta, bytes)?;
        let Preprocessor {
            rgb, rows, row_of, ..
        } = self;
        let src = match meta.format {
            PixelFormat::Yuyv => {
                if self.src_w % 2 == 1 {
                    return Err(ImageError::OddYuyvWidth { width: meta.width });
                }
                yuyv::Yuyv {
                    bytes,
                    src_w: self.src_w,
                    taps: &self.yuyv_taps,
                    yt: &self.yt,
                    range: self.yuyv_range,
                    cols: &mut self.cols,
                    acc: &mut self.acc,
                }
                .run(self.out_h, emit);
                return Ok(());
            }
            PixelFormat::Rgb24 => Src::Rgb(bytes),
            PixelFormat::Mjpeg => {
                decode_jpeg_into(bytes, meta.width, meta.height, rgb)?;
                Src::Rgb(rgb)
            }
        };
        *row_of = [usize::MAX; 2];
        for oy in 0..self.out_h {
            self.acc.fill(0);
            for (sy, wy) in self.yt.of(oy) {
                let slot = match row_of.iter().position(|r| *r == sy) {
                    Some(s) => s,
                    None => {
                        // Evict the slot holding the older (smaller) row: rows only go down.
                        let s = if row_of[0] == usize::MAX
                            || (row_of[1] != usize::MAX && row_of[0] < row_of[1])
                        {
                            0
                        } else {
                            1
                        };
                        horizontal(&src, sy, self.src_w, &self.xt, &mut rows[s]);
                        row_of[s] = sy;
                        s
                    }
                };
                for (a, h) in self.acc.iter_mut().zip(&rows[slot]) {
                    *a += wy * *h;
                }
            }
            emit(oy, &self.acc);
        }
        Ok(())
    }
}

enum Src<'a> {
    Rgb(&'a [u8]),
}

/// Average source row `sy` horizontally into `row` (`out_w*3`, units of 1/256 code).
fn horizontal(src: &Src, sy: usize, src_w: usize, xt: &Taps, row: &mut [u32]) {
    let n = row.len() / 3;
    let round = 1 << (H_SHIFT - 1);
    match src {
        Src::Rgb(b) => {
            let line = &b[sy * src_w * 3..(sy + 1) * src_w * 3];
            for ox in 0..n {
                let mut s = [0u32; 3];
                for (x, w) in xt.of(ox) {
                    let p = &line[3 * x..3 * x + 3];
                    s[0] += w * p[0] as u32;
                    s[1] += w * p[1] as u32;
                    s[2] += w * p[2] as u32;
                }
                for c in 0..3 {
                    row[3 * ox + c] = (s[c] + round) >> H_SHIFT;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
