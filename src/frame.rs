//! Frames: the bytes a camera delivers and what came with them, and the pixel conversions
//! every consumer shares (YUYV and MJPEG to RGB, see [`convert`]).
//!
//! This is the bottom layer between the devices and the model: the camera backends fill
//! [`FrameBuf`]s, the model's image contract (`model::image`) reads them. It knows neither.

pub mod convert;

use serde::Deserialize;
use std::time::Duration;
use thiserror::Error;

/// A frame that cannot be used as it is.
#[derive(Debug, Error)]
pub enum FrameError {
    /// The backend delivered more bytes than the buffer sized at start holds.
    #[error("camera: frame of {len} bytes does not fit the {capacity}-byte buffer")]
    TooLarge {
        /// Bytes delivered.
        len: usize,
        /// Bytes the buffer holds.
        capacity: usize,
    },
    /// Fewer bytes than the frame's size and format need.
    #[error("camera: frame is {got} bytes, a {width}x{height} {format:?} frame needs {need}")]
    Short {
        /// Frame width in pixels.
        width: u32,
        /// Frame height in pixels.
        height: u32,
        /// Its pixel format.
        format: PixelFormat,
        /// Bytes delivered.
        got: usize,
        /// Bytes needed.
        need: usize,
    },
    /// A compressed frame that does not decode.
    #[error("camera: cannot decode {format:?} frame: {what}")]
    Decode {
        /// Its pixel format.
        format: PixelFormat,
        /// The decoder's message.
        what: String,
    },
    /// A [`FrameBuf`] read before any frame was put into it.
    #[error("{0}: the frame buffer holds no frame")]
    Empty(&'static str),
}

/// How a frame's bytes are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PixelFormat {
    /// YUV 4:2:2, Y0 U Y1 V, 2 bytes per pixel.
    Yuyv,
    /// Motion-JPEG: one JPEG per frame.
    Mjpeg,
    /// Packed RGB, 3 bytes per pixel (replay and simulator).
    Rgb24,
}

/// What came with a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameMeta {
    /// Driver sequence number (gaps = frames the driver dropped).
    pub sequence: u32,
    /// Age of the frame when [`Camera::latest`] returned it (capture timestamp → now).
    pub age: Duration,
    /// Frame width in pixels.
    pub width: u32,
    /// Frame height in pixels.
    pub height: u32,
    /// How the frame's bytes are laid out.
    pub format: PixelFormat,
}

/// A frame buffer sized once at start-up and reused for every frame.
#[derive(Debug)]
pub struct FrameBuf {
    data: Vec<u8>,
    len: usize,
    /// What came with the frame held; `None` until the first fill.
    pub meta: Option<FrameMeta>,
}

impl FrameBuf {
    /// A buffer that holds frames of up to `capacity` bytes.
    pub fn with_capacity(capacity: usize) -> Self {
        FrameBuf {
            data: vec![0; capacity],
            len: 0,
            meta: None,
        }
    }
    /// The largest frame it holds, in bytes.
    pub fn capacity(&self) -> usize {
        self.data.len()
    }
    /// The frame's bytes (`bytesused`, not the whole buffer).
    pub fn bytes(&self) -> &[u8] {
        &self.data[..self.len]
    }
    /// Copy `src` in; errors (without touching the old frame) if it does not fit.
    pub fn fill(&mut self, src: &[u8], meta: FrameMeta) -> Result<(), FrameError> {
        if src.len() > self.data.len() {
            return Err(FrameError::TooLarge {
                len: src.len(),
                capacity: self.data.len(),
            });
        }
        self.data[..src.len()].copy_from_slice(src);
        self.len = src.len();
        self.meta = Some(meta);
        Ok(())
    }
    /// Write in place: `f` gets the whole buffer and returns how many bytes it wrote.
    pub fn fill_with(&mut self, meta: FrameMeta, f: impl FnOnce(&mut [u8]) -> usize) {
        let n = f(&mut self.data);
        self.len = n.min(self.data.len());
        self.meta = Some(meta);
    }
}

/// What a crop must be, for messages: fractions `[x0, y0, x1, y1]` of the raw frame.
pub const CROP_EXPECTED: &str =
    "[x0, y0, x1, y1] fractions with 0 <= x0 < x1 <= 1 and 0 <= y0 < y1 <= 1";

/// The one check of a crop (the manifest's `image.crop`, the board's `camera.crop`).
pub fn crop_is_valid(crop: [f32; 4]) -> bool {
    let [x0, y0, x1, y1] = crop;
    (0.0..1.0).contains(&x0)
        && (0.0..1.0).contains(&y0)
        && x1 > x0
        && y1 > y0
        && x1 <= 1.0
        && y1 <= 1.0
}
