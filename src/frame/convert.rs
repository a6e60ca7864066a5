//! Pixel conversions shared by the preprocessor, the snapshot command and the backends.
//!
//! - YUYV → RGB: BT.601, limited ("studio") range — what UVC webcams send. Fixed point
//!   (8.8) through 256-entry tables: `R = (298·(Y−16) + 409·(V−128) + 128) >> 8`,
//!   `G = (298·(Y−16) − 100·(U−128) − 208·(V−128) + 128) >> 8`,
//!   `B = (298·(Y−16) + 516·(U−128) + 128) >> 8`, clamped to 0..=255.
//! - MJPEG: decoded with the `image` crate (zune-jpeg underneath; webcam frames without
//!   Huffman tables get the standard MJPEG tables).

use super::{FrameBuf, FrameError, FrameMeta, PixelFormat};
use image::{ImageDecoder, RgbImage};

/// The fixed-point BT.601 tables (one `i32` per code value and term).
#[derive(Debug, Clone)]
pub struct YuvTables {
    y: [i32; 256],
    rv: [i32; 256],
    gu: [i32; 256],
    gv: [i32; 256],
    bu: [i32; 256],
}

impl YuvTables {
    /// Build the tables (boxed: 5 KiB of `i32`s).
    pub fn new() -> Box<YuvTables> {
        let mut t = Box::new(YuvTables {
            y: [0; 256],
            rv: [0; 256],
            gu: [0; 256],
            gv: [0; 256],
            bu: [0; 256],
        });
        for i in 0..256 {
            let c = i as i32 - 16;
            let d = i as i32 - 128;
            t.y[i] = 298 * c + 128;
            t.rv[i] = 409 * d;
            t.gu[i] = -100 * d;
            t.gv[i] = -208 * d;
            t.bu[i] = 516 * d;
        }
        t
    }

    /// One pixel, `[r, g, b]`.
    #[inline]
    pub fn rgb(&self, y: u8, u: u8, v: u8) -> [u8; 3] {
        let yy = self.y[y as usize];
        let clamp = |x: i32| (x >> 8).clamp(0, 255) as u8;
        [
            clamp(yy + self.rv[v as usize]),
            clamp(yy + self.gu[u as usize] + self.gv[v as usize]),
            clamp(yy + self.bu[u as usize]),
        ]
    }

    /// Pixel `x` of a YUYV row (`Y0 U Y1 V` per pixel pair); `row` must hold it.
    #[inline]
    pub fn yuyv_at(&self, row: &[u8], x: usize) -> [u8; 3] {
        let pair = (x & !1) * 2;
        self.rgb(row[2 * x], row[pair + 1], row[pair + 3])
    }
}

/// Bytes a `width`×`height` frame needs (`None` for MJPEG: it varies).
pub fn frame_len(format: PixelFormat, width: u32, height: u32) -> Option<usize> {
    let px = width as usize * height as usize;
    match format {
        PixelFormat::Yuyv => Some(px * 2),
        PixelFormat::Rgb24 => Some(px * 3),
        PixelFormat::Mjpeg => None,
    }
}

/// `ShortFrame` if `bytes` is too short for `meta` (MJPEG: only non-empty is checked).
pub fn check_len(meta: &FrameMeta, bytes: &[u8]) -> Result<(), FrameError> {
    let need = frame_len(meta.format, meta.width, meta.height).unwrap_or(1);
    if bytes.len() < need {
        return Err(FrameError::Short {
            width: meta.width,
            height: meta.height,
            format: meta.format,
            got: bytes.len(),
            need,
        });
    }
    Ok(())
}

fn decode_err(what: impl std::fmt::Display) -> FrameError {
    FrameError::Decode {
        format: PixelFormat::Mjpeg,
        what: what.to_string(),
    }
}

/// Decode one MJPEG frame into `out` (packed RGB, exactly `width*height*3` bytes).
///
/// The caller's buffer is reused; the decoder itself allocates per frame (it copies the
/// compressed input and keeps its own MCU buffers) — that cost belongs to the `image` crate.
pub fn decode_jpeg_into(
    bytes: &[u8],
    width: u32,
    height: u32,
    out: &mut [u8],
) -> Result<(), FrameError> {
    let dec =
        image::codecs::jpeg::JpegDecoder::new(std::io::Cursor::new(bytes)).map_err(decode_err)?;
    let (w, h) = dec.dimensions();
    if (w, h) != (width, height) {
        return Err(decode_err(format!(
            "the JPEG is {w}x{h}, the camera was set up for {width}x{height}"
        )));
    }
    if dec.color_type() != image::ColorType::Rgb8 {
        return Err(decode_err(format!(
            "expected a colour (RGB) JPEG, got {:?}",
            dec.color_type()
        )));
    }
    let need = width as usize * height as usize * 3;
    if out.len() != need {
        return Err(decode_err(format!(
            "decode buffer is {} bytes, need {need}",
            out.len()
        )));
    }
    dec.read_image(out).map_err(decode_err)
}

/// The whole frame as an RGB image (for snapshots; allocates).
pub fn to_rgb_image(frame: &FrameBuf) -> Result<RgbImage, FrameError> {
    let meta = frame.meta.ok_or(FrameError::Empty("converting to RGB"))?;
    let bytes = frame.bytes();
    check_len(&meta, bytes)?;
    let (w, h) = (meta.width as usize, meta.height as usize);
    let mut rgb = vec![0u8; w * h * 3];
    match meta.format {
        PixelFormat::Rgb24 => rgb.copy_from_slice(&bytes[..w * h * 3]),
        PixelFormat::Yuyv => {
            let t = YuvTables::new();
            for (src, dst) in bytes.chunks_exact(w * 2).zip(rgb.chunks_exact_mut(w * 3)) {
                for x in 0..w {
                    dst[3 * x..3 * x + 3].copy_from_slice(&t.yuyv_at(src, x));
                }
            }
        }
        PixelFormat::Mjpeg => decode_jpeg_into(bytes, meta.width, meta.height, &mut rgb)?,
    }
    // `rgb` is exactly w·h·3 bytes, so this cannot fail; say so rather than panic.
    RgbImage::from_raw(meta.width, meta.height, rgb).ok_or(FrameError::Short {
        width: meta.width,
        height: meta.height,
        format: PixelFormat::Rgb24,
        got: 0,
        need: w * h * 3,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn close(got: [u8; 3], want: [u8; 3]) -> bool {
        got.iter()
            .zip(want)
            .all(|(g, w)| (*g as i32 - w as i32).abs() <= 2)
    }

    #[test]
    fn bt601_limited_range_pure_colours() {
        let t = YuvTables::new();
        assert_eq!(t.rgb(235, 128, 128), [255, 255, 255]);
        assert_eq!(t.rgb(16, 128, 128), [0, 0, 0]);
        assert!(
            close(t.rgb(126, 128, 128), [128, 128, 128]),
            "{:?}",
            t.rgb(126, 128, 128)
        );
        assert!(
            close(t.rgb(81, 90, 240), [255, 0, 0]),
            "red {:?}",
            t.rgb(81, 90, 240)
        );
        assert!(
            close(t.rgb(145, 54, 34), [0, 255, 0]),
            "green {:?}",
            t.rgb(145, 54, 34)
        );
        assert!(
            close(t.rgb(41, 240, 110), [0, 0, 255]),
            "blue {:?}",
            t.rgb(41, 240, 110)
        );
        // Out-of-range codes clamp instead of wrapping.
        assert_eq!(t.rgb(255, 128, 128), [255, 255, 255]);
        assert_eq!(t.rgb(0, 128, 128), [0, 0, 0]);
    }

    #[test]
    fn yuyv_pairs_share_chroma() {
        let t = YuvTables::new();
        // Pixel 0 white (Y=235), pixel 1 black (Y=16), neutral chroma; then a red pair.
        let row = [235, 128, 16, 128, 81, 90, 81, 240];
        assert_eq!(t.yuyv_at(&row, 0), [255, 255, 255]);
        assert_eq!(t.yuyv_at(&row, 1), [0, 0, 0]);
        assert!(close(t.yuyv_at(&row, 2), [255, 0, 0]));
        assert!(close(t.yuyv_at(&row, 3), [255, 0, 0]));
    }

    #[test]
    fn jpeg_round_trip_and_wrong_size() {
        let img = RgbImage::from_fn(32, 16, |x, _| {
            if x < 16 {
                image::Rgb([250, 10, 10])
            } else {
                image::Rgb([10, 10, 250])
            }
        });
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
            .encode_image(&img)
            .unwrap();
        let mut out = vec![0u8; 32 * 16 * 3];
        decode_jpeg_into(&jpeg, 32, 16, &mut out).unwrap();
        assert!(out[0] > 200 && out[2] < 50, "left is red: {:?}", &out[..3]);
        let px = (8 * 32 + 30) * 3;
        assert!(
            out[px + 2] > 200 && out[px] < 50,
            "right is blue: {:?}",
            &out[px..px + 3]
        );
        let e = decode_jpeg_into(&jpeg, 640, 480, &mut vec![0; 640 * 480 * 3]).unwrap_err();
        assert!(e.to_string().contains("32x16"), "{e}");
        let e = decode_jpeg_into(&jpeg[..40], 32, 16, &mut out).unwrap_err();
        assert!(matches!(e, FrameError::Decode { .. }), "{e}");
    }

    #[test]
    fn to_rgb_image_checks_length() {
        let mut f = FrameBuf::with_capacity(64);
        let meta = FrameMeta {
            sequence: 0,
            age: Duration::ZERO,
            width: 4,
            height: 4,
            format: PixelFormat::Yuyv,
        };
        f.fill(&[16; 31], meta).unwrap();
        assert!(matches!(
            to_rgb_image(&f),
            Err(FrameError::Short {
                got: 31,
                need: 32,
                ..
            })
        ));
        f.fill(&[235, 128, 235, 128].repeat(8), meta).unwrap();
        let img = to_rgb_image(&f).unwrap();
        assert_eq!(img.dimensions(), (4, 4));
        assert!(img.pixels().all(|p| p.0 == [255, 255, 255]));
    }
}
