//! The simulated webcam's picture: a pinhole camera over the table, tiny-skia for the
//! drawing, YUYV (or RGB24) out.
//!
//! # The view
//! [`View::webcam`] is the fixed mount: a camera clamped at the front-right corner of
//! the table, ≈ 45 cm up, looking down at the workspace in front of the arm, with a
//! 62° horizontal field of view (a typical cheap webcam). Change it with
//! [`Renderer::set_view`] (e.g. to match a real mount for a sim-to-real check).
//!
//! # A frame
//! 1. Copy the cached background (wall, table, grid, objects, their shadows; see
//!    [`super::scene`]) — redrawn only after `set_scene`/`set_view`.
//! 2. The arm's shadow on the table (one translucent fill of all link capsules).
//! 3. The arm, far parts first: base, links as tapered capsules (thickness in perspective),
//!    servo joints as discs with a hub, gripper body, two fingers whose gap is the
//!    kinematic opening.
//! 4. Pack RGBA → YUYV with the sensor look ([`super::yuv`]) straight into the
//!    caller's [`FrameBuf`].
//!
//! Allocation per frame: none here (pixmaps, the path builder and the vignette tables
//! are made in [`Renderer::new`]). The arm is 22 fills, and each tiny-skia `fill_path`
//! allocates ~3 small scratch buffers of its own: ≈ 67 short-lived allocations a frame,
//! checked by `tests/sim_alloc.rs`. See [`super::draw`].

use super::draw::{Canvas, Pt, rgb, shade, with_alpha};
use super::kinematics::{ArmPoints, Vec3, add, cross, dot, scale, sub, unit};
use super::scene::{Object, Scene, draw_background, draw_objects, on_table};
use super::yuv::{Look, Packer};
use crate::camera::{CameraError, FrameBuf, FrameError, FrameMeta, PixelFormat};
use tiny_skia::{Color, PathBuilder, Pixmap};

/// Where the simulated webcam sits and what it looks at (world frame, mm).
pub const WEBCAM_EYE: Vec3 = [590.0, -330.0, 420.0];
/// The point the simulated webcam looks at (world frame, mm).
pub const WEBCAM_TARGET: Vec3 = [180.0, 0.0, 60.0];
/// The simulated webcam's horizontal field of view, degrees.
pub const WEBCAM_HFOV_DEG: f32 = 62.0;
/// Points closer to the camera than this are not drawn.
const NEAR_MM: f32 = 20.0;

/// A pinhole camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    eye: Vec3,
    right: Vec3,
    up: Vec3,
    fwd: Vec3,
    f_px: f32,
    cx: f32,
    cy: f32,
}

impl View {
    /// A camera at `eye` looking at `target` (`+z` up), `hfov_deg` wide, on a
    /// `width`×`height` image.
    pub fn look_at(eye: Vec3, target: Vec3, hfov_deg: f32, width: u32, height: u32) -> View {
        let fwd = unit(sub(target, eye));
        let right = unit(cross(fwd, [0.0, 0.0, 1.0]));
        let up = cross(right, fwd);
        let f_px = width as f32 / 2.0 / (hfov_deg.to_radians() / 2.0).tan();
        View {
            eye,
            right,
            up,
            fwd,
            f_px,
            cx: width as f32 / 2.0,
            cy: height as f32 / 2.0,
        }
    }

    /// The fixed webcam mount (see the module docs).
    pub fn webcam(width: u32, height: u32) -> View {
        View::look_at(WEBCAM_EYE, WEBCAM_TARGET, WEBCAM_HFOV_DEG, width, height)
    }

    /// Where the camera is (world frame, mm).
    pub fn eye(&self) -> Vec3 {
        self.eye
    }

    /// Distance of `p` along the viewing direction.
    pub fn depth(&self, p: Vec3) -> f32 {
        dot(sub(p, self.eye), self.fwd)
    }

    /// The pixel `p` lands on (x right, y down; may be off the image), `None` if `p` is
    /// behind the camera or not finite.
    pub fn project(&self, p: Vec3) -> Option<Pt> {
        let d = sub(p, self.eye);
        let z = dot(d, self.fwd);
        if z.is_nan() || z < NEAR_MM {
            return None;
        }
        let k = self.f_px / z;
        let q = (
            self.cx + k * dot(d, self.right),
            self.cy - k * dot(d, self.up),
        );
        (q.0.is_finite() && q.1.is_finite()).then_some(q)
    }

    /// How many pixels `mm` spans at `p`, across the line of sight.
    pub fn radius_px(&self, p: Vec3, mm: f32) -> f32 {
        self.f_px * mm / self.depth(p).max(NEAR_MM)
    }
}

/// Draws frames of one scene from one view. Owns every buffer a frame needs.
pub struct Renderer {
    view: View,
    scene: Scene,
    /// Objects that move (the physics' objects), drawn every frame over the background.
    moving: Vec<Object>,
    background: Pixmap,
    frame: Pixmap,
    pb: Option<PathBuilder>,
    background_ok: bool,
    packer: Packer,
}

impl Renderer {
    /// A `width`×`height` renderer (even width for YUYV) with the [`View::webcam`] view
    /// and the [`Look::WEBCAM`] sensor look.
    pub fn new(width: u32, height: u32, scene: Scene) -> Result<Renderer, CameraError> {
        let size_err = || CameraError::Sim {
            what: format!("cannot render a {width}x{height} frame"),
        };
        if !width.is_multiple_of(2) {
            return Err(size_err());
        }
        Ok(Renderer {
            view: View::webcam(width, height),
            scene,
            moving: Vec::new(),
            background: Pixmap::new(width, height).ok_or_else(size_err)?,
            frame: Pixmap::new(width, height).ok_or_else(size_err)?,
            pb: Some(PathBuilder::with_capacity(256, 1024)),
            background_ok: false,
            packer: Packer::new(width, height, Look::WEBCAM),
        })
    }

    /// Frame width, pixels.
    pub fn width(&self) -> u32 {
        self.frame.width()
    }
    /// Frame height, pixels.
    pub fn height(&self) -> u32 {
        self.frame.height()
    }
    /// The current view.
    pub fn view(&self) -> &View {
        &self.view
    }
    /// The current scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Replace the scene (the background is redrawn on the next frame).
    pub fn set_scene(&mut self, scene: Scene) {
        self.scene = scene;
        self.background_ok = false;
    }

    /// The objects that move, drawn every frame over the cached background (the table,
    /// its marks and the scene's own objects). Reuses its buffer: no allocation once it
    /// has held as many objects.
    pub fn set_objects(&mut self, objects: &[Object]) {
        self.moving.clear();
        self.moving.extend_from_slice(objects);
    }

    /// Replace the view (the background is redrawn on the next frame).
    pub fn set_view(&mut self, view: View) {
        self.view = view;
        self.background_ok = false;
    }

    /// Sensor noise and vignette ([`Look::CLEAN`] for exact colours).
    pub fn set_look(&mut self, look: Look) {
        self.packer = Packer::new(self.width(), self.height(), look);
    }

    /// The last drawn frame as RGBA (opaque, so premultiplied = straight).
    pub fn pixmap(&self) -> &Pixmap {
        &self.frame
    }

    /// Draw the scene with the arm at `arm` into the internal RGBA frame.
    pub fn draw(&mut self, arm: &ArmPoints) {
        if !self.background_ok {
            draw_background(
                &mut Canvas::new(&mut self.background, &mut self.pb),
                &self.view,
                &self.scene,
            );
            self.background_ok = true;
        }
        self.frame
            .data_mut()
            .copy_from_slice(self.background.data());
        if !self.moving.is_empty() {
            draw_objects(
                &mut Canvas::new(&mut self.frame, &mut self.pb),
                &self.view,
                &self.moving,
            );
        }
        draw_arm(
            &mut Canvas::new(&mut self.frame, &mut self.pb),
            &self.view,
            arm,
        );
    }

    /// Bytes a frame of `format` needs.
    pub fn frame_bytes(&self, format: PixelFormat) -> Option<usize> {
        crate::frame::convert::frame_len(format, self.width(), self.height())
            .filter(|_| format != PixelFormat::Mjpeg)
    }

    /// Draw `arm` and pack the frame into `out` as `meta.format` (YUYV or RGB24), with
    /// `meta.sequence` seeding the sensor noise. `meta`'s size must be the renderer's.
    pub fn render(
        &mut self,
        arm: &ArmPoints,
        out: &mut FrameBuf,
        meta: FrameMeta,
    ) -> Result<(), CameraError> {
        let need = self
            .frame_bytes(meta.format)
            .ok_or_else(|| CameraError::Sim {
                what: format!("renders only yuyv or rgb24, not {:?}", meta.format),
            })?;
        if (meta.width, meta.height) != (self.width(), self.height()) {
            return Err(CameraError::Sim {
                what: format!(
                    "renders {}x{}, the frame asks for {}x{}",
                    self.width(),
                    self.height(),
                    meta.width,
                    meta.height
                ),
            });
        }
        if out.capacity() < need {
            return Err(FrameError::TooLarge {
                len: need,
                capacity: out.capacity(),
            }
            .into());
        }
        self.draw(arm);
        let (rgba, packer) = (self.frame.data(), &self.packer);
        out.fill_with(meta, |buf| match meta.format {
            PixelFormat::Yuyv => packer.pack_yuyv(rgba, meta.sequence, buf),
            _ => packer.pack_rgb(rgba, buf),
        });
        Ok(())
    }
}

/// Colours of the arm: black anodised brackets, black servos, silver fingers.
const BRACKET: [u8; 3] = [48, 50, 56];
const SERVO: [u8; 3] = [22, 22, 26];
const HUB: [u8; 3] = [175, 175, 182];
const FINGER: [u8; 3] = [168, 170, 178];

fn c3(c: [u8; 3]) -> Color {
    rgb(c[0], c[1], c[2])
}

/// One part of the arm, drawn as a capsule `a`→`b` with radii in mm.
#[derive(Clone, Copy)]
struct Part {
    a: Vec3,
    b: Vec3,
    ra: f32,
    rb: f32,
    color: [u8; 3],
    /// Draw a servo disc with a hub at `a`.
    joint: bool,
}

/// The base: an upright cylinder of `radius` from the table to `height`, drawn as its
/// bottom rim, the camera-facing side quads (one fill) and a lighter top.
fn turntable(cv: &mut Canvas, view: &View, radius: f32, height: f32) {
    const N: usize = 32;
    let ring = |r: f32, z: f32| {
        let mut pts = [(0.0f32, 0.0f32); N];
        for (i, q) in pts.iter_mut().enumerate() {
            let (s, c) = (i as f32 * std::f32::consts::TAU / N as f32).sin_cos();
            match view.project([r * c, r * s, z]) {
                Some(p) => *q = p,
                None => return None,
            }
        }
        Some(pts)
    };
    let (Some(bottom), Some(top), Some(plate)) = (
        ring(radius, 0.0),
        ring(radius, height),
        ring(radius * 0.6, height),
    ) else {
        return;
    };
    let side = c3(SERVO);
    cv.polygon(&bottom, side);
    let eye = view.eye();
    cv.fill(side, |pb| {
        for i in 0..N {
            let j = (i + 1) % N;
            let (s, c) = ((i as f32 + 0.5) * std::f32::consts::TAU / N as f32).sin_cos();
            if dot(
                [c, s, 0.0],
                sub(eye, [radius * c, radius * s, height / 2.0]),
            ) > 0.0
            {
                super::draw::poly(pb, &[bottom[i], bottom[j], top[j], top[i]]);
            }
        }
    });
    cv.polygon(&top, shade(side, 2.2));
    cv.polygon(&plate, shade(side, 1.5));
}

fn draw_arm(cv: &mut Canvas, view: &View, arm: &ArmPoints) {
    let seg = |a, b, ra, rb, color, joint| Part {
        a,
        b,
        ra,
        rb,
        color,
        joint,
    };
    // The base: a squat turntable, then the shoulder bracket rising from it.
    let base_top = [0.0, 0.0, 42.0];
    let parts = [
        seg(arm.base, base_top, 52.0, 52.0, SERVO, false),
        seg(base_top, arm.shoulder, 30.0, 22.0, BRACKET, false),
        seg(arm.shoulder, arm.elbow, 13.0, 11.0, BRACKET, true),
        seg(arm.elbow, arm.wrist, 10.0, 8.0, BRACKET, true),
        seg(arm.wrist, arm.palm, 14.0, 13.0, SERVO, true),
        seg(
            arm.finger_roots[0],
            arm.finger_tips[0],
            4.0,
            3.5,
            FINGER,
            false,
        ),
        seg(
            arm.finger_roots[1],
            arm.finger_tips[1],
            4.0,
            3.5,
            FINGER,
            false,
        ),
    ];

    // Shadow: every part's centre line dropped onto the table, one translucent fill.
    cv.fill(Color::from_rgba8(30, 22, 15, 60), |pb| {
        for p in &parts[1..] {
            let (Some(a), Some(b)) = (view.project(on_table(p.a)), view.project(on_table(p.b)))
            else {
                continue;
            };
            let r = |q: Vec3, mm: f32| view.radius_px(on_table(q), mm);
            super::draw::capsule(pb, a, r(p.a, p.ra), b, r(p.b, p.rb));
        }
    });

    turntable(cv, view, 52.0, base_top[2]);

    // Far parts first (by the depth of their middle); the base is already drawn.
    let mut order = [1usize, 2, 3, 4, 5, 6];
    let mid_depth = |i: usize| view.depth(scale(add(parts[i].a, parts[i].b), 0.5));
    order.sort_unstable_by(|&i, &j| mid_depth(j).total_cmp(&mid_depth(i)));
    let light = unit(super::scene::LIGHT);
    for i in order {
        let p = parts[i];
        let (Some(a), Some(b)) = (view.project(p.a), view.project(p.b)) else {
            continue;
        };
        // Lighter when the link faces the light side-on.
        let dir = unit(sub(p.b, p.a));
        let k = 0.85 + 0.5 * (1.0 - dot(dir, light).abs());
        let (ra, rb) = (view.radius_px(p.a, p.ra), view.radius_px(p.b, p.rb));
        cv.capsule(a, ra, b, rb, shade(c3(p.color), k));
        if p.color == BRACKET {
            // The bracket's lit edge: a thin lighter line along the top.
            let off = |q: Pt, r: f32| (q.0, q.1 - r * 0.55);
            cv.capsule(
                off(a, ra),
                ra * 0.22,
                off(b, rb),
                rb * 0.22,
                with_alpha(shade(c3(p.color), 2.6), 0.7),
            );
        }
        if p.joint {
            let r = view.radius_px(p.a, 17.0);
            cv.circle(a, r, c3(SERVO));
            cv.circle(a, r * 0.3, c3(HUB));
        }
    }
    // The fingertips' ends, so a closed gripper still reads as two fingers.
    for t in arm.finger_tips {
        if let Some(q) = view.project(t) {
            cv.circle(q, view.radius_px(t, 2.0), shade(c3(FINGER), 0.6));
        }
    }
}
