//! The static part of a frame drawn: table, grid, shadows and the objects, far to near
//! (the module docs of [`super`] say in what order and why).

use super::{Object, Scene, things};
use crate::sim::draw::{Canvas, Pt, rgb, shade, with_alpha};
use crate::sim::kinematics::{Vec3, add, dot, scale, sub, unit};
use crate::sim::render::View;
use tiny_skia::Color;

/// Where the light comes from (unit vector, mostly overhead).
pub const LIGHT: Vec3 = [0.25, -0.35, 0.9];

fn light() -> Vec3 {
    unit(LIGHT)
}

/// Lambert shading with ambient light for a face with normal `n`.
pub fn lit(c: Color, n: Vec3) -> Color {
    shade(c, 0.55 + 0.5 * dot(unit(n), light()).max(0.0))
}

/// Where `p` casts its shadow on the table.
pub fn on_table(p: Vec3) -> Vec3 {
    let l = light();
    [p[0] - l[0] * p[2] / l[2], p[1] - l[1] * p[2] / l[2], 0.0]
}

pub(super) fn col(c: [u8; 3]) -> Color {
    rgb(c[0], c[1], c[2])
}

/// A point on the table plane at height `z`, rotated by `yaw` about `at`.
pub(super) fn local(at: [f32; 2], yaw: f32, u: f32, v: f32, z: f32) -> Vec3 {
    let (s, c) = yaw.sin_cos();
    [at[0] + u * c - v * s, at[1] + u * s + v * c, z]
}

/// Projects `pts` into `out`; false if any is behind the camera.
fn project_all(view: &View, pts: &[Vec3], out: &mut Vec<Pt>) -> bool {
    out.clear();
    for p in pts {
        match view.project(*p) {
            Some(q) => out.push(q),
            None => return false,
        }
    }
    true
}

pub(super) fn polygon3(cv: &mut Canvas, view: &View, pts: &[Vec3], color: Color) {
    let mut q = Vec::with_capacity(pts.len());
    if project_all(view, pts, &mut q) {
        cv.polygon(&q, color);
    }
}

/// Convex hull (monotone chain) of 2-D points (table plane or screen).
fn hull(mut pts: Vec<Pt>) -> Vec<Pt> {
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let cross = |o: Pt, a: Pt, b: Pt| (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0);
    let mut h: Vec<Pt> = Vec::with_capacity(pts.len() * 2);
    let n = pts.len();
    for pass in 0..2 {
        let start = if pass == 0 { 0 } else { h.len() };
        for k in 0..n {
            let p = if pass == 0 { pts[k] } else { pts[n - 1 - k] };
            while h.len() >= start + 2 && cross(h[h.len() - 2], h[h.len() - 1], p) <= 0.0 {
                h.pop();
            }
            h.push(p);
        }
        h.pop();
    }
    h
}

/// The shadow of a solid whose outline is `foot` (on the table) and `top` (at height).
fn shadow(cv: &mut Canvas, view: &View, foot: &[Vec3], top: &[Vec3]) {
    let flat = foot
        .iter()
        .copied()
        .chain(top.iter().map(|p| on_table(*p)))
        .map(|p| (p[0], p[1]))
        .collect();
    let pts: Vec<Vec3> = hull(flat).into_iter().map(|(x, y)| [x, y, 0.2]).collect();
    polygon3(cv, view, &pts, Color::from_rgba8(40, 30, 20, 70));
}

/// Draws the wall, the table, its tape marks and the scene's objects.
pub fn draw_background(cv: &mut Canvas, view: &View, scene: &Scene) {
    draw_table(cv, view, scene);
    draw_objects(cv, view, &scene.objects);
}

/// Draws the wall, the table with its grid and the tape marks.
fn draw_table(cv: &mut Canvas, view: &View, scene: &Scene) {
    cv.pixmap.fill(col(scene.wall_color));
    let [x0, y0, x1, y1] = scene.table;
    let table = col(scene.table_color);
    // The table's front edge (a strip below the top) for depth.
    polygon3(
        cv,
        view,
        &[
            [x1, y0, 0.0],
            [x1, y1, 0.0],
            [x1, y1, -25.0],
            [x1, y0, -25.0],
        ],
        shade(table, 0.7),
    );
    polygon3(
        cv,
        view,
        &[[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]],
        table,
    );
    if scene.grid_mm > 0.0 {
        let g = scene.grid_mm;
        let xs = ((x0 / g).ceil() as i32..=(x1 / g).floor() as i32)
            .map(|i| ([i as f32 * g, y0, 0.0], [i as f32 * g, y1, 0.0]));
        let ys = ((y0 / g).ceil() as i32..=(y1 / g).floor() as i32)
            .map(|i| ([x0, i as f32 * g, 0.0], [x1, i as f32 * g, 0.0]));
        let segs = xs
            .chain(ys)
            .filter_map(|(a, b)| Some((view.project(a)?, view.project(b)?)));
        cv.lines(segs, 0.55, with_alpha(shade(table, 0.6), 0.35));
    }
    things::draw_marks(cv, view, &scene.marks);
}

/// Flat things on the table first (towels, wraps, plates' shadows), then shadows, then the
/// solid objects far to near, then what is held in the air.
pub fn draw_objects(cv: &mut Canvas, view: &View, objects: &[Object]) {
    let flat = |o: &Object| matches!(o, Object::Towel { .. } | Object::Wrap { lift: 0.0, .. });
    let air = |o: &Object| {
        matches!(o, Object::HeldTowel { .. })
            || matches!(o, Object::Wrap { lift, .. } if *lift > 0.0)
    };
    for o in objects.iter().filter(|o| flat(o)) {
        draw_object(cv, view, o);
    }
    for o in objects {
        shadow_of(cv, view, o);
    }
    let mut solids: Vec<&Object> = objects.iter().filter(|o| !flat(o) && !air(o)).collect();
    let depth = |o: &Object| {
        let at = things::centre(o);
        view.depth([at[0], at[1], 0.0])
    };
    solids.sort_by(|a, b| depth(b).total_cmp(&depth(a)));
    for o in solids {
        draw_object(cv, view, o);
    }
    for o in objects.iter().filter(|o| air(o)) {
        draw_object(cv, view, o);
    }
}

fn cube_corners(at: [f32; 2], size: f32, yaw: f32, z: f32) -> [Vec3; 4] {
    let h = size / 2.0;
    [
        local(at, yaw, -h, -h, z),
        local(at, yaw, h, -h, z),
        local(at, yaw, h, h, z),
        local(at, yaw, -h, h, z),
    ]
}

pub(super) fn circle_pts(at: [f32; 2], r: f32, z: f32, n: usize) -> Vec<Vec3> {
    (0..n)
        .map(|i| local(at, i as f32 * std::f32::consts::TAU / n as f32, r, 0.0, z))
        .collect()
}

fn shadow_of(cv: &mut Canvas, view: &View, o: &Object) {
    match *o {
        Object::Cube { at, size, yaw, .. } => {
            shadow(
                cv,
                view,
                &cube_corners(at, size, yaw, 0.0),
                &cube_corners(at, size, yaw, size),
            );
        }
        Object::Cylinder {
            at, radius, height, ..
        } => {
            shadow(
                cv,
                view,
                &circle_pts(at, radius, 0.0, 32),
                &circle_pts(at, radius, height, 32),
            );
        }
        Object::Block {
            at,
            half,
            height,
            yaw,
            ..
        } => {
            shadow(
                cv,
                view,
                &things::block_corners(at, half, yaw, 0.0),
                &things::block_corners(at, half, yaw, height),
            );
        }
        Object::Plate { at, radius, height } => {
            shadow(
                cv,
                view,
                &circle_pts(at, radius, 0.0, 32),
                &circle_pts(at, radius, height, 32),
            );
        }
        Object::Towel { .. }
        | Object::Pliers { .. }
        | Object::Wrap { .. }
        | Object::HeldTowel { .. } => {}
    }
}

fn draw_object(cv: &mut Canvas, view: &View, o: &Object) {
    let eye = view.eye();
    match *o {
        Object::Cube {
            at,
            size,
            yaw,
            color,
        } => {
            let (b, t) = (
                cube_corners(at, size, yaw, 0.0),
                cube_corners(at, size, yaw, size),
            );
            for i in 0..4 {
                let j = (i + 1) % 4;
                let face = [b[i], b[j], t[j], t[i]];
                let mid = scale(add(add(b[i], b[j]), add(t[i], t[j])), 0.25);
                let n = sub(mid, [at[0], at[1], size / 2.0]);
                if dot(n, sub(eye, mid)) > 0.0 {
                    polygon3(cv, view, &face, lit(col(color), n));
                }
            }
            polygon3(cv, view, &t, lit(col(color), [0.0, 0.0, 1.0]));
        }
        Object::Cylinder {
            at,
            radius,
            height,
            color,
        } => {
            let n = 48;
            let (b, t) = (
                circle_pts(at, radius, 0.0, n),
                circle_pts(at, radius, height, n),
            );
            // An underlay of the whole silhouette, so the anti-aliased seams between the
            // shaded side strips blend with blue rather than with the table.
            let silhouette = hull(
                b.iter()
                    .chain(&t)
                    .filter_map(|p| view.project(*p))
                    .collect(),
            );
            cv.polygon(&silhouette, shade(col(color), 0.8));
            for i in 0..n {
                let j = (i + 1) % n;
                let mid = scale(add(b[i], t[j]), 0.5);
                let normal = sub(mid, [at[0], at[1], mid[2]]);
                if dot(normal, sub(eye, mid)) > 0.0 {
                    polygon3(cv, view, &[b[i], b[j], t[j], t[i]], lit(col(color), normal));
                }
            }
            polygon3(cv, view, &t, lit(col(color), [0.0, 0.0, 1.0]));
            let rim = circle_pts(at, radius * 0.8, height + 0.1, n);
            polygon3(
                cv,
                view,
                &rim,
                lit(shade(col(color), 1.08), [0.0, 0.0, 1.0]),
            );
        }
        Object::Towel {
            at,
            size,
            yaw,
            color,
        } => {
            let [l, w] = [size[0] / 2.0, size[1] / 2.0];
            let c = col(color);
            let pt = |u, v| local(at, yaw, u, v, 0.5);
            polygon3(cv, view, &[pt(-l, -w), pt(l, -w), pt(l, w), pt(-l, w)], c);
            // Woven stripes along the length, and a folded-back corner.
            let segs = (1..(size[1] / 6.0) as i32).filter_map(|k| {
                let v = -w + k as f32 * 6.0;
                Some((view.project(pt(-l, v))?, view.project(pt(l, v))?))
            });
            cv.lines(segs, 0.6, with_alpha(shade(c, 0.75), 0.5));
            polygon3(
                cv,
                view,
                &[pt(l - 40.0, w), pt(l, w), pt(l, w - 32.0)],
                shade(c, 1.2),
            );
        }
        Object::Wrap { .. }
        | Object::Plate { .. }
        | Object::Block { .. }
        | Object::HeldTowel { .. } => {
            things::draw(cv, view, o);
        }
        Object::Pliers {
            at,
            yaw,
            grip,
            open,
        } => {
            let p = |u: f32, v: f32| view.project(local(at, yaw, u, v, 5.0));
            let r = |mm: f32| view.radius_px(local(at, yaw, 0.0, 0.0, 5.0), mm);
            let metal = rgb(150, 152, 158);
            // Each half is a straight lever through the pivot, opened by `open`.
            let (sh, ch) = (open / 2.0).sin_cos();
            let jy = 42.0 * sh + 1.5;
            let (Some(o), Some(jaw_a), Some(jaw_b)) =
                (p(0.0, 0.0), p(42.0 * ch, jy), p(42.0 * ch, -jy))
            else {
                return;
            };
            let (Some(h1), Some(h2), Some(g1), Some(g2)) = (
                p(-115.0 * ch, 115.0 * sh + 5.0),
                p(-115.0 * ch, -115.0 * sh - 5.0),
                p(-38.0 * ch, 38.0 * sh + 5.0),
                p(-38.0 * ch, -38.0 * sh - 5.0),
            ) else {
                return;
            };
            cv.capsule(o, r(6.0), h1, r(3.5), metal);
            cv.capsule(o, r(6.0), h2, r(3.5), metal);
            cv.capsule(g1, r(6.0), h1, r(7.0), col(grip));
            cv.capsule(g2, r(6.0), h2, r(7.0), shade(col(grip), 0.85));
            cv.capsule(o, r(7.0), jaw_a, r(2.5), shade(metal, 0.9));
            cv.capsule(o, r(7.0), jaw_b, r(2.5), metal);
            cv.circle(o, r(4.0), shade(metal, 0.6));
        }
    }
}
