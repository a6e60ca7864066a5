//! RGB → YUYV, BT.601 limited range: the inverse of what `frame::convert` (and any UVC
//! driver consumer) does, so a rendered frame takes the real YUYV → RGB path.
//!
//! Per pixel (8-bit fixed point, rounded):
//! `Y = 16 + (66·R + 129·G + 25·B + 128) >> 8`,
//! `U = 128 + (−38·R − 74·G + 112·B + 128) >> 8`,
//! `V = 128 + (112·R − 94·G − 18·B + 128) >> 8`;
//! a YUYV pair `Y0 U Y1 V` carries both pixels' luma and the mean of their chroma
//! (4:2:2, as a sensor's ISP produces it), computed from the pair's summed RGB
//! (`(… + 256) >> 9`, the same rounding).
//!
//! The "webcam look" ([`Look`]) is applied to luma only, as it is packed: a separable
//! vignette (corners darker by `vignette`) and sensor noise (±`noise` code values, a hash
//! of pixel and frame number, so a frame is reproducible from its sequence number). Both
//! off ([`Look::CLEAN`]) gives the exact formula above.

/// Luma effects of the simulated sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Look {
    /// Amplitude of the luma noise, code values (0: none).
    pub noise: u8,
    /// How much darker the corners are, 0..1 (0: none).
    pub vignette: f32,
}

impl Look {
    /// No noise, no vignette: the exact BT.601 values.
    pub const CLEAN: Look = Look {
        noise: 0,
        vignette: 0.0,
    };
    /// What the simulator uses by default: a cheap webcam's grain and fall-off.
    pub const WEBCAM: Look = Look {
        noise: 3,
        vignette: 0.18,
    };
}

/// BT.601 limited range `(Y, U, V)` of one sRGB pixel.
#[inline]
pub fn rgb_to_yuv(r: u8, g: u8, b: u8) -> (u8, u8, u8) {
    let (r, g, b) = (i32::from(r), i32::from(g), i32::from(b));
    let y = 16 + ((66 * r + 129 * g + 25 * b + 128) >> 8);
    let u = 128 + ((-38 * r - 74 * g + 112 * b + 128) >> 8);
    let v = 128 + ((112 * r - 94 * g - 18 * b + 128) >> 8);
    (y as u8, u.clamp(0, 255) as u8, v.clamp(0, 255) as u8)
}

/// Precomputed vignette gains (8.8 fixed point per column and per row).
#[derive(Debug, Clone)]
pub struct Packer {
    look: Look,
    gx: Vec<u16>,
    gy: Vec<u16>,
}

impl Packer {
    /// A packer for `width`×`height` frames with `look` (vignette gains computed here).
    pub fn new(width: u32, height: u32, look: Look) -> Packer {
        // Gain 1 − v·d² per axis (d = −1..1 from the centre), so a corner gets ≈ (1 − v)².
        let gains = |n: u32| -> Vec<u16> {
            let half = n as f32 / 2.0;
            let v = (look.vignette / 2.0).clamp(0.0, 0.5);
            (0..n)
                .map(|i| {
                    (256.0 * (1.0 - v * ((i as f32 + 0.5 - half) / half).powi(2))).round() as u16
                })
                .collect()
        };
        Packer {
            look,
            gx: gains(width),
            gy: gains(height),
        }
    }

    /// The sensor look it applies.
    pub fn look(&self) -> Look {
        self.look
    }

    /// Packs premultiplied-but-opaque RGBA rows (`width*height*4` bytes) into YUYV
    /// (`width*height*2` bytes) in `out`; `frame` seeds the noise. Returns bytes written.
    pub fn pack_yuyv(&self, rgba: &[u8], frame: u32, out: &mut [u8]) -> usize {
        let w = self.gx.len();
        let n = w * self.gy.len();
        let clean = self.look == Look::CLEAN;
        for (y, (src, dst)) in rgba[..n * 4]
            .chunks_exact(w * 4)
            .zip(out[..n * 2].chunks_exact_mut(w * 2))
            .enumerate()
        {
            let gy = u32::from(self.gy[y]);
            for (x, (s, d)) in src.chunks_exact(8).zip(dst.chunks_exact_mut(4)).enumerate() {
                let [r0, g0, b0, _, r1, g1, b1, _] =
                    [s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7]].map(i32::from);
                let y0 = 16 + ((66 * r0 + 129 * g0 + 25 * b0 + 128) >> 8);
                let y1 = 16 + ((66 * r1 + 129 * g1 + 25 * b1 + 128) >> 8);
                // The pair's chroma from the summed RGB (= the rounded mean of both).
                let (r, g, b) = (r0 + r1, g0 + g1, b0 + b1);
                let u = 128 + ((-38 * r - 74 * g + 112 * b + 256) >> 9);
                let v = 128 + ((112 * r - 94 * g - 18 * b + 256) >> 9);
                let (y0, y1) = if clean {
                    (y0 as u8, y1 as u8)
                } else {
                    let px = 2 * x;
                    (
                        self.luma(y0 as u8, px, y, gy, frame),
                        self.luma(y1 as u8, px + 1, y, gy, frame),
                    )
                };
                d[0] = y0;
                d[1] = u.clamp(0, 255) as u8;
                d[2] = y1;
                d[3] = v.clamp(0, 255) as u8;
            }
        }
        n * 2
    }

    /// Packs the same pixels as RGB24 (no look applied). Returns bytes written.
    pub fn pack_rgb(&self, rgba: &[u8], out: &mut [u8]) -> usize {
        let n = self.gx.len() * self.gy.len();
        for (s, d) in rgba[..n * 4]
            .chunks_exact(4)
            .zip(out[..n * 3].chunks_exact_mut(3))
        {
            d.copy_from_slice(&s[..3]);
        }
        n * 3
    }

    #[inline]
    fn luma(&self, y: u8, px: usize, row: usize, gy: u32, frame: u32) -> u8 {
        let g = u32::from(self.gx[px]) * gy; // 16.16
        let mut v = 16 + (((i32::from(y) - 16) * g as i32) >> 16);
        if self.look.noise > 0 {
            let a = i32::from(self.look.noise);
            let h = hash(px as u32, row as u32, frame) >> 16; // 0..65536
            v += ((h * (2 * a as u32 + 1)) >> 16) as i32 - a;
        }
        v.clamp(1, 254) as u8
    }
}

/// A cheap integer hash (no state, so frames are reproducible).
#[inline]
fn hash(x: u32, y: u32, f: u32) -> u32 {
    let mut h =
        x.wrapping_mul(0x9E37_79B1) ^ y.wrapping_mul(0x85EB_CA77) ^ f.wrapping_mul(0xC2B2_AE3D);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^ (h >> 12)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::convert::YuvTables;

    /// The float BT.601 limited-range decoder (independent of the fixed-point tables).
    fn decode(y: u8, u: u8, v: u8) -> [f32; 3] {
        let (y, u, v) = (
            1.164 * (f32::from(y) - 16.0),
            f32::from(u) - 128.0,
            f32::from(v) - 128.0,
        );
        [y + 1.596 * v, y - 0.392 * u - 0.813 * v, y + 2.017 * u].map(|c| c.clamp(0.0, 255.0))
    }

    #[test]
    fn pure_colours_round_trip_within_3_through_both_decoders() {
        let t = YuvTables::new();
        let packer = Packer::new(4, 2, Look::CLEAN);
        let levels = [0u8, 1, 17, 64, 100, 128, 160, 200, 254, 255];
        let mut out = [0u8; 16];
        for &r in &levels {
            for &g in &levels {
                for &b in &levels {
                    let rgba: Vec<u8> = (0..8).flat_map(|_| [r, g, b, 255]).collect();
                    assert_eq!(packer.pack_yuyv(&rgba, 7, &mut out), 16);
                    let want = [r, g, b];
                    for x in 0..4 {
                        let got = t.yuyv_at(&out[..8], x);
                        let f = decode(out[2 * x], out[(x & !1) * 2 + 1], out[(x & !1) * 2 + 3]);
                        for c in 0..3 {
                            let d = (i32::from(got[c]) - i32::from(want[c])).abs();
                            assert!(d <= 3, "{want:?} → {:?} → {got:?} (tables)", &out[..4]);
                            assert!(
                                (f[c] - f32::from(want[c])).abs() <= 3.0,
                                "{want:?} → {f:?} (float)"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn pairs_share_the_mean_chroma_and_keep_their_own_luma() {
        let packer = Packer::new(2, 1, Look::CLEAN);
        let mut out = [0u8; 4];
        packer.pack_yuyv(&[255, 255, 255, 255, 0, 0, 0, 255], 0, &mut out);
        assert_eq!(out, [235, 128, 16, 128]);
        packer.pack_yuyv(&[0, 0, 255, 255, 0, 0, 255, 255], 0, &mut out);
        assert_eq!((out[0], out[1], out[3]), (41, 240, 110), "BT.601 blue");
    }

    #[test]
    fn look_darkens_corners_and_adds_bounded_reproducible_noise() {
        let (w, h) = (64, 48);
        let rgba: Vec<u8> = (0..w * h).flat_map(|_| [128, 128, 128, 255]).collect();
        let mut clean = vec![0u8; w * h * 2];
        Packer::new(w as u32, h as u32, Look::CLEAN).pack_yuyv(&rgba, 0, &mut clean);
        let cam = Packer::new(w as u32, h as u32, Look::WEBCAM);
        let (mut a, mut b, mut c) = (
            vec![0u8; w * h * 2],
            vec![0u8; w * h * 2],
            vec![0u8; w * h * 2],
        );
        cam.pack_yuyv(&rgba, 1, &mut a);
        cam.pack_yuyv(&rgba, 1, &mut b);
        cam.pack_yuyv(&rgba, 2, &mut c);
        assert_eq!(a, b, "same frame number, same noise");
        assert_ne!(a, c, "noise changes from frame to frame");
        let centre = (h / 2 * w + w / 2) * 2;
        assert!((i32::from(a[centre]) - i32::from(clean[centre])).abs() <= 3);
        assert!(
            i32::from(a[0]) < i32::from(clean[0]) - 10,
            "corner {} vs {}",
            a[0],
            clean[0]
        );
        assert_eq!((a[1], a[3]), (clean[1], clean[3]), "chroma untouched");
    }
}
