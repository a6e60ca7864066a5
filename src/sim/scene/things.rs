//! The tasks' objects as the camera draws them (bubble wrap, plates, boxes, a held towel),
//! the tape marks, and the world → drawable objects mapping.

use super::{Canvas, Mark, Object, View, circle_pts, col, lit, local, polygon3};
use crate::servo::kinematics::Vec3;
use crate::sim::draw::{rgb, shade, with_alpha};
use crate::sim::world::{Kind, World};

/// Colours of the tasks' objects.
const WRAP: [u8; 3] = [214, 228, 236];
const PLATE: [u8; 3] = [236, 236, 230];
const BIG_BOX: [u8; 3] = [160, 110, 60];
const SMALL_BOX: [u8; 3] = [200, 40, 35];
const TOWEL: [u8; 3] = [70, 150, 80];
const GRIP: [u8; 3] = [230, 120, 30];

/// Where an object stands (for the painter's depth order).
pub(super) fn centre(o: &Object) -> [f32; 2] {
    match *o {
        Object::Cube { at, .. }
        | Object::Cylinder { at, .. }
        | Object::Pliers { at, .. }
        | Object::Towel { at, .. }
        | Object::Wrap { at, .. }
        | Object::Plate { at, .. }
        | Object::Block { at, .. }
        | Object::HeldTowel { at, .. } => at,
    }
}

/// The corners of a box's outline at height `z`.
pub(super) fn block_corners(at: [f32; 2], half: [f32; 2], yaw: f32, z: f32) -> [Vec3; 4] {
    let [a, b] = half;
    [
        local(at, yaw, -a, -b, z),
        local(at, yaw, a, -b, z),
        local(at, yaw, a, b, z),
        local(at, yaw, -a, b, z),
    ]
}

/// Draws a wrap, plate, box or held towel.
pub(super) fn draw(cv: &mut Canvas, view: &View, o: &Object) {
    let eye = view.eye();
    match *o {
        Object::Wrap {
            at,
            half,
            yaw,
            lift,
        } => {
            let z = lift + 4.0;
            let c = col(WRAP);
            polygon3(
                cv,
                view,
                &block_corners(at, [half, half], yaw, z),
                with_alpha(c, 0.9),
            );
            // The bubbles: a grid of darker dots.
            let r = view.radius_px(local(at, yaw, 0.0, 0.0, z), 2.2);
            for i in -2..=2 {
                for j in -2..=2 {
                    let p = local(at, yaw, i as f32 * half * 0.38, j as f32 * half * 0.38, z);
                    if let Some(q) = view.project(p) {
                        cv.circle(q, r, shade(c, 0.82));
                    }
                }
            }
        }
        Object::Plate { at, radius, height } => {
            let n = 40;
            let top = circle_pts(at, radius, height, n);
            let base = circle_pts(at, radius * 0.75, 0.0, n);
            let c = col(PLATE);
            for i in 0..n {
                let j = (i + 1) % n;
                let mid = [at[0], at[1], height / 2.0];
                let side = [base[i], base[j], top[j], top[i]];
                let normal = [top[i][0] - mid[0], top[i][1] - mid[1], 0.0];
                let to_eye = [eye[0] - top[i][0], eye[1] - top[i][1], eye[2] - top[i][2]];
                if normal[0] * to_eye[0] + normal[1] * to_eye[1] > 0.0 {
                    polygon3(cv, view, &side, lit(c, normal));
                }
            }
            polygon3(cv, view, &top, lit(c, [0.0, 0.0, 1.0]));
            let well = circle_pts(at, radius * 0.72, height * 0.4, n);
            polygon3(cv, view, &well, shade(c, 0.9));
        }
        Object::Block {
            at,
            half,
            height,
            yaw,
            color,
        } => {
            let (b, t) = (
                block_corners(at, half, yaw, 0.0),
                block_corners(at, half, yaw, height),
            );
            for i in 0..4 {
                let j = (i + 1) % 4;
                let face = [b[i], b[j], t[j], t[i]];
                let mid = [
                    (b[i][0] + b[j][0]) / 2.0,
                    (b[i][1] + b[j][1]) / 2.0,
                    height / 2.0,
                ];
                let n = [mid[0] - at[0], mid[1] - at[1], 0.0];
                let to_eye = [eye[0] - mid[0], eye[1] - mid[1], eye[2] - mid[2]];
                if n[0] * to_eye[0] + n[1] * to_eye[1] > 0.0 {
                    polygon3(cv, view, &face, lit(col(color), n));
                }
            }
            polygon3(cv, view, &t, lit(col(color), [0.0, 0.0, 1.0]));
        }
        Object::HeldTowel {
            at,
            size,
            yaw,
            lift,
            color,
        } => {
            // Hanging from the gripper: the middle up, the long ends drooping.
            let [l, w] = [size[0] / 2.0, size[1] / 2.0];
            let c = col(color);
            let pt = |u: f32, v: f32, z: f32| local(at, yaw, u, v, z);
            let (top, end) = (lift + 6.0, (lift - 0.3 * l).max(1.0));
            polygon3(
                cv,
                view,
                &[
                    pt(-l, -w, end),
                    pt(0.0, -w, top),
                    pt(0.0, w, top),
                    pt(-l, w, end),
                ],
                shade(c, 0.85),
            );
            polygon3(
                cv,
                view,
                &[
                    pt(0.0, -w, top),
                    pt(l, -w, end),
                    pt(l, w, end),
                    pt(0.0, w, top),
                ],
                c,
            );
        }
        _ => {}
    }
}

/// Tape marks: strips of pale tape on the table.
pub(super) fn draw_marks(cv: &mut Canvas, view: &View, marks: &[Mark]) {
    let tape = with_alpha(rgb(240, 240, 225), 0.9);
    for m in marks {
        let pts: Vec<Vec3> = match *m {
            Mark::Circle { at, radius } => circle_pts(at, radius, 0.3, 48),
            Mark::Rect { at, half, yaw } => block_corners(at, half, yaw, 0.3).to_vec(),
        };
        let n = pts.len();
        let segs =
            (0..n).filter_map(|i| Some((view.project(pts[i])?, view.project(pts[(i + 1) % n])?)));
        let width = view.radius_px(pts[0], 9.0);
        cv.lines(segs, width, tape);
    }
}

/// What the camera should draw for the world's objects now (appended to `out`).
pub fn objects_of(w: &World, out: &mut Vec<Object>) {
    for i in 0..w.len() {
        let s = w.state(i);
        out.push(match s.kind {
            Kind::Wrap { half } => Object::Wrap {
                at: s.at,
                half,
                yaw: s.yaw,
                lift: s.lift,
            },
            Kind::Plate { radius } => Object::Plate {
                at: s.at,
                radius,
                height: s.kind.height(),
            },
            Kind::Block { half, height } => Object::Block {
                at: s.at,
                half,
                height,
                yaw: s.yaw,
                color: if half[0] >= 45.0 { BIG_BOX } else { SMALL_BOX },
            },
            Kind::Towel { half } if s.held => Object::HeldTowel {
                at: s.at,
                size: [2.0 * half[0], 2.0 * half[1]],
                yaw: s.yaw,
                lift: s.lift,
                color: TOWEL,
            },
            Kind::Towel { half } => Object::Towel {
                at: s.at,
                size: [2.0 * half[0], 2.0 * half[1]],
                yaw: s.yaw,
                color: TOWEL,
            },
            Kind::Pliers => Object::Pliers {
                at: s.at,
                yaw: s.yaw,
                grip: GRIP,
                open: s.open,
            },
        });
    }
}
