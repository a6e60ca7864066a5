//! Contact sheets: a grid PNG of thumbnails of chosen frames, each with the joint pulses
//! commanded at that tick, for looking at a run at a glance.
//!
//! # A cell
//! ```text
//! ┌────────────────┐
//! │ 160×120 frame  │  area-averaged from the frame (any size; YUYV, RGB24 or MJPEG)
//! ├────────────────┤
//! │ ███████──┼──── │  one bar per joint, board order: filled from min_us to the pulse,
//! │ ████─────┼──── │  the tick mark at centre_us; no bar for a missing or 0 (released)
//! │ …              │  pulse
//! │ 1234           │  the label: the frame's sequence number, or the tick given to
//! └────────────────┘  `add_labelled` (a built-in 3×5 digit font, drawn 2× )
//! ```
//! Cells fill rows of `cols`, left to right. Thumbnails are kept as RGB in one buffer
//! allocated in [`ContactSheet::new`]; `add` allocates only for MJPEG frames (decoding).
//! Frames past `max_frames` are not kept (`add` returns `Ok(false)`).

use crate::camera::{CameraError, FrameBuf, FrameError, PixelFormat};
use crate::frame::convert::{YuvTables, check_len, to_rgb_image};
use crate::servo::{ArmConfig, MAX_ARM_JOINTS};
use image::{ImageError, ImageFormat, Rgb, RgbImage};
use std::path::Path;

/// Thumbnail width, pixels.
pub const THUMB_W: u32 = 160;
/// Thumbnail height, pixels.
pub const THUMB_H: u32 = 120;
/// Space around and between cells.
pub const PAD: u32 = 6;
const BAR_H: u32 = 4;
const BAR_GAP: u32 = 2;
/// Digits are 3×5 font pixels drawn at this scale.
const DIGIT_SCALE: u32 = 2;
const LABEL_H: u32 = 5 * DIGIT_SCALE + 4;

/// 3×5 digits, row-major from the top-left, most significant bit first.
const DIGITS: [u16; 10] = [
    0b111_101_101_101_111,
    0b010_110_010_010_111,
    0b111_001_111_100_111,
    0b111_001_111_001_111,
    0b101_101_111_001_001,
    0b111_100_111_001_111,
    0b111_100_111_101_111,
    0b111_001_001_001_001,
    0b111_101_111_101_111,
    0b111_101_111_001_111,
];

/// Bar colours by joint index.
const JOINT_COLOURS: [[u8; 3]; MAX_ARM_JOINTS] = [
    [230, 80, 70],
    [240, 170, 40],
    [230, 220, 60],
    [90, 200, 90],
    [70, 170, 230],
    [170, 110, 230],
    [230, 120, 190],
    [200, 200, 200],
];

#[derive(Debug, Clone, Copy)]
struct Limits {
    min: u16,
    centre: u16,
    max: u16,
}

#[derive(Debug, Clone)]
struct Entry {
    pulses: heapless::Vec<u16, MAX_ARM_JOINTS>,
    label: u64,
}

/// Collects thumbnails and pulses; [`ContactSheet::write`] lays them out.
pub struct ContactSheet {
    cols: u32,
    max_frames: usize,
    joints: heapless::Vec<Limits, MAX_ARM_JOINTS>,
    thumbs: Vec<u8>,
    entries: Vec<Entry>,
    tables: Box<YuvTables>,
}

impl ContactSheet {
    /// A sheet of up to `max_frames` cells in rows of `cols` (at least 1), with bars
    /// scaled by the joints of `arm` (in board order).
    pub fn new(cols: u32, max_frames: usize, arm: &ArmConfig) -> ContactSheet {
        let joints = arm
            .joints
            .iter()
            .take(MAX_ARM_JOINTS)
            .map(|j| Limits {
                min: j.min_us,
                centre: j.centre_us,
                max: j.max_us,
            })
            .collect();
        ContactSheet {
            cols: cols.max(1),
            max_frames,
            joints,
            thumbs: vec![0; max_frames * (THUMB_W * THUMB_H * 3) as usize],
            entries: Vec::with_capacity(max_frames),
            tables: YuvTables::new(),
        }
    }

    /// How many frames the sheet holds.
    pub fn len(&self) -> usize {
        self.entries.len()
    }
    /// Whether no frame has been added yet.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Size of one cell (thumbnail, bars, label), without padding.
    pub fn cell_size(&self) -> (u32, u32) {
        (
            THUMB_W,
            THUMB_H + BAR_GAP + self.joints.len() as u32 * (BAR_H + BAR_GAP) + LABEL_H,
        )
    }

    /// Size of the PNG `write` makes now: `cols` cells wide, as many rows as needed (at
    /// least one).
    pub fn size(&self) -> (u32, u32) {
        let (cw, ch) = self.cell_size();
        let rows = (self.entries.len().max(1) as u32).div_ceil(self.cols);
        (PAD + self.cols * (cw + PAD), PAD + rows * (ch + PAD))
    }

    /// Add `frame` labelled with its sequence number; `pulses` are the commanded pulses
    /// in board joint order. `Ok(false)`: the sheet is full.
    pub fn add(&mut self, frame: &FrameBuf, pulses: &[u16]) -> Result<bool, CameraError> {
        let seq = frame.meta.map_or(0, |m| u64::from(m.sequence));
        self.add_labelled(frame, pulses, seq)
    }

    /// [`add`](Self::add) with a label of your choice (e.g. the control tick).
    pub fn add_labelled(
        &mut self,
        frame: &FrameBuf,
        pulses: &[u16],
        label: u64,
    ) -> Result<bool, CameraError> {
        if self.entries.len() >= self.max_frames {
            return Ok(false);
        }
        let meta = frame.meta.ok_or(FrameError::Empty("contact sheet"))?;
        let bytes = frame.bytes();
        check_len(&meta, bytes)?;
        let (w, h) = (meta.width as usize, meta.height as usize);
        let n = (THUMB_W * THUMB_H * 3) as usize;
        let thumb = &mut self.thumbs[self.entries.len() * n..][..n];
        match meta.format {
            PixelFormat::Yuyv => {
                let t = &self.tables;
                downscale(w, h, thumb, |x, y| {
                    t.yuyv_at(&bytes[y * w * 2..][..w * 2], x)
                });
            }
            PixelFormat::Rgb24 => downscale(w, h, thumb, |x, y| {
                let i = (y * w + x) * 3;
                [bytes[i], bytes[i + 1], bytes[i + 2]]
            }),
            PixelFormat::Mjpeg => {
                let img = to_rgb_image(frame)?;
                downscale(w, h, thumb, |x, y| img.get_pixel(x as u32, y as u32).0);
            }
        }
        let pulses = pulses.iter().copied().take(MAX_ARM_JOINTS).collect();
        self.entries.push(Entry { pulses, label });
        Ok(true)
    }

    /// Lay the cells out and write a PNG to `path`.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<(), ImageError> {
        self.image().save_with_format(path, ImageFormat::Png)
    }

    /// The sheet as an image (what `write` saves).
    pub fn image(&self) -> RgbImage {
        let (w, h) = self.size();
        let (cw, ch) = self.cell_size();
        let mut img = RgbImage::from_pixel(w, h, Rgb([34, 34, 38]));
        let n = (THUMB_W * THUMB_H * 3) as usize;
        for (i, e) in self.entries.iter().enumerate() {
            let (x0, y0) = (
                PAD + (i as u32 % self.cols) * (cw + PAD),
                PAD + (i as u32 / self.cols) * (ch + PAD),
            );
            let thumb = &self.thumbs[i * n..][..n];
            for (k, px) in thumb.chunks_exact(3).enumerate() {
                let k = k as u32;
                img.put_pixel(
                    x0 + k % THUMB_W,
                    y0 + k / THUMB_W,
                    Rgb([px[0], px[1], px[2]]),
                );
            }
            let mut y = y0 + THUMB_H + BAR_GAP;
            for (j, lim) in self.joints.iter().enumerate() {
                let frac = |p: u16| {
                    f32::from(p.saturating_sub(lim.min)) / f32::from((lim.max - lim.min).max(1))
                };
                let px = |p: u16| ((frac(p).min(1.0) * (THUMB_W - 1) as f32).round()) as u32;
                rect(&mut img, x0, y, THUMB_W, BAR_H, [70, 70, 76]);
                if let Some(&p) = e.pulses.get(j).filter(|p| **p != 0) {
                    rect(&mut img, x0, y, px(p) + 1, BAR_H, JOINT_COLOURS[j]);
                }
                rect(&mut img, x0 + px(lim.centre), y, 1, BAR_H, [250, 250, 250]);
                y += BAR_H + BAR_GAP;
            }
            number(&mut img, x0, y + 2, e.label);
        }
        img
    }
}

/// Area-average a `w`×`h` picture (`src(x, y)`) into a THUMB_W×THUMB_H RGB buffer.
fn downscale(w: usize, h: usize, out: &mut [u8], src: impl Fn(usize, usize) -> [u8; 3]) {
    let (tw, th) = (THUMB_W as usize, THUMB_H as usize);
    for ty in 0..th {
        let (ya, yb) = (ty * h / th, ((ty + 1) * h / th).max(ty * h / th + 1).min(h));
        for tx in 0..tw {
            let (xa, xb) = (tx * w / tw, ((tx + 1) * w / tw).max(tx * w / tw + 1).min(w));
            let mut sum = [0u32; 3];
            for y in ya..yb {
                for x in xa..xb {
                    let p = src(x, y);
                    for c in 0..3 {
                        sum[c] += u32::from(p[c]);
                    }
                }
            }
            let count = ((yb - ya) * (xb - xa)).max(1) as u32;
            let o = (ty * tw + tx) * 3;
            for c in 0..3 {
                out[o + c] = ((sum[c] + count / 2) / count) as u8;
            }
        }
    }
}

fn rect(img: &mut RgbImage, x: u32, y: u32, w: u32, h: u32, c: [u8; 3]) {
    for yy in y..(y + h).min(img.height()) {
        for xx in x..(x + w).min(img.width()) {
            img.put_pixel(xx, yy, Rgb(c));
        }
    }
}

/// `n` in the 3×5 font at `(x, y)`, DIGIT_SCALE× (clipped to the image).
fn number(img: &mut RgbImage, x: u32, y: u32, n: u64) {
    let mut digits = heapless::Vec::<u8, 20>::new();
    let mut v = n;
    loop {
        let _ = digits.push((v % 10) as u8);
        v /= 10;
        if v == 0 {
            break;
        }
    }
    let s = DIGIT_SCALE;
    for (i, &d) in digits.iter().rev().enumerate() {
        let dx = x + i as u32 * 4 * s;
        for bit in 0..15 {
            if DIGITS[usize::from(d)] & (1 << (14 - bit)) != 0 {
                rect(
                    img,
                    dx + (bit % 3) * s,
                    y + (bit / 3) * s,
                    s,
                    s,
                    [235, 235, 235],
                );
            }
        }
    }
}
