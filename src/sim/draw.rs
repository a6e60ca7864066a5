//! Screen-space drawing on a tiny-skia pixmap, with one reused `PathBuilder`.
//!
//! Every shape is a *filled* path (no `stroke_path`: tiny-skia's stroker builds and
//! allocates a second path per call). Thick lines are capsules built by hand: one convex
//! contour (two sides and two half circles as cubics), so the non-zero fill never cancels
//! out where parts overlap. Many thin lines go into one path and one fill call; their
//! quads all wind the same way, so crossings stay filled and alpha is applied once.
//!
//! Allocation: the `PathBuilder`'s verb and point vectors are kept across calls
//! (`finish()` → fill → `Path::clear()` → builder again) and only grow. tiny-skia's
//! `fill_path` itself still allocates per call — its edge list (`Vec<Edge>`, 64 to start)
//! and the anti-aliasing run buffers (two `Vec`s as wide as the shape's bounds): ~3
//! allocations a fill, freed before it returns. tiny-skia offers no way to keep them;
//! that is the only per-frame allocation of the renderer.

use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Transform};

/// A point on the screen, pixels (y down).
pub type Pt = (f32, f32);

/// Cubic Bézier control distance for a quarter circle of radius 1.
const KAPPA: f32 = 0.552_284_8;

/// An opaque colour from 8-bit sRGB.
pub fn rgb(r: u8, g: u8, b: u8) -> Color {
    Color::from_rgba8(r, g, b, 255)
}

/// `c` with each channel multiplied by `k` (clamped), alpha kept.
pub fn shade(c: Color, k: f32) -> Color {
    let f = |x: f32| (x * k).clamp(0.0, 1.0);
    Color::from_rgba(f(c.red()), f(c.green()), f(c.blue()), c.alpha()).unwrap_or(c)
}

/// `c` with alpha `a`.
pub fn with_alpha(c: Color, a: f32) -> Color {
    let mut c = c;
    c.set_alpha(a.clamp(0.0, 1.0));
    c
}

/// Fills shapes onto `pixmap`.
pub struct Canvas<'a> {
    /// The pixmap drawn on.
    pub pixmap: &'a mut Pixmap,
    pb: &'a mut Option<PathBuilder>,
    paint: Paint<'static>,
}

impl<'a> Canvas<'a> {
    /// `pb` is the caller's reused builder (`None` the first time).
    pub fn new(pixmap: &'a mut Pixmap, pb: &'a mut Option<PathBuilder>) -> Canvas<'a> {
        let paint = Paint {
            anti_alias: true,
            ..Default::default()
        };
        Canvas { pixmap, pb, paint }
    }

    /// Build a path with `build` and fill it with `color`. Degenerate or non-finite
    /// input is skipped (nothing drawn).
    pub fn fill(&mut self, color: Color, build: impl FnOnce(&mut PathBuilder)) {
        let mut pb = self.pb.take().unwrap_or_default();
        pb.clear();
        build(&mut pb);
        if pb.len() < 3 {
            pb.clear();
            *self.pb = Some(pb);
            return;
        }
        match pb.finish() {
            Some(path) => {
                self.paint.set_color(color);
                self.pixmap.fill_path(
                    &path,
                    &self.paint,
                    FillRule::Winding,
                    Transform::identity(),
                    None,
                );
                *self.pb = Some(path.clear());
            }
            // Non-finite points: nothing drawn; a fresh builder costs one allocation.
            None => *self.pb = Some(PathBuilder::new()),
        }
    }

    /// A filled polygon.
    pub fn polygon(&mut self, pts: &[Pt], color: Color) {
        self.fill(color, |pb| poly(pb, pts));
    }

    /// A filled circle.
    pub fn circle(&mut self, c: Pt, r: f32, color: Color) {
        self.fill(color, |pb| {
            if r > 0.0 {
                pb.push_circle(c.0, c.1, r)
            }
        });
    }

    /// A thick line with round ends, radius `ra` at `a` and `rb` at `b`.
    pub fn capsule(&mut self, a: Pt, ra: f32, b: Pt, rb: f32, color: Color) {
        self.fill(color, |pb| capsule(pb, a, ra, b, rb));
    }

    /// Many thin lines (`half` px half width) in one fill.
    pub fn lines(&mut self, segs: impl Iterator<Item = (Pt, Pt)>, half: f32, color: Color) {
        self.fill(color, |pb| {
            for (a, b) in segs {
                let Some((nx, ny)) = normal(a, b) else {
                    continue;
                };
                let (ox, oy) = (nx * half, ny * half);
                poly(
                    pb,
                    &[
                        (a.0 + ox, a.1 + oy),
                        (b.0 + ox, b.1 + oy),
                        (b.0 - ox, b.1 - oy),
                        (a.0 - ox, a.1 - oy),
                    ],
                );
            }
        });
    }
}

/// Unit normal (to the left) of `a → b`, `None` if they coincide.
fn normal(a: Pt, b: Pt) -> Option<Pt> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len = dx.hypot(dy);
    (len > 1e-4 && len.is_finite()).then(|| (-dy / len, dx / len))
}

/// Adds a closed polygon contour.
pub fn poly(pb: &mut PathBuilder, pts: &[Pt]) {
    let Some((first, rest)) = pts.split_first() else {
        return;
    };
    pb.move_to(first.0, first.1);
    for p in rest {
        pb.line_to(p.0, p.1);
    }
    pb.close();
}

/// Adds a capsule contour (a circle if `a` and `b` coincide).
pub fn capsule(pb: &mut PathBuilder, a: Pt, ra: f32, b: Pt, rb: f32) {
    let Some((nx, ny)) = normal(a, b) else {
        pb.push_circle(a.0, a.1, ra.max(rb));
        return;
    };
    let (tx, ty) = (ny, -nx); // along a → b
    pb.move_to(a.0 + nx * ra, a.1 + ny * ra);
    pb.line_to(b.0 + nx * rb, b.1 + ny * rb);
    half_circle(pb, b, (nx * rb, ny * rb), (tx * rb, ty * rb));
    pb.line_to(a.0 - nx * ra, a.1 - ny * ra);
    half_circle(pb, a, (-nx * ra, -ny * ra), (-tx * ra, -ty * ra));
    pb.close();
}

/// Two quarter circles around `c` from `c + p` through `c + q` to `c − p` (`p ⊥ q`,
/// both of length r), as cubics.
fn half_circle(pb: &mut PathBuilder, c: Pt, p: Pt, q: Pt) {
    let k = KAPPA;
    let (px, py, qx, qy) = (p.0, p.1, q.0, q.1);
    pb.cubic_to(
        c.0 + px + qx * k,
        c.1 + py + qy * k,
        c.0 + qx + px * k,
        c.1 + qy + py * k,
        c.0 + qx,
        c.1 + qy,
    );
    pb.cubic_to(
        c.0 + qx - px * k,
        c.1 + qy - py * k,
        c.0 - px + qx * k,
        c.1 - py + qy * k,
        c.0 - px,
        c.1 - py,
    );
}
