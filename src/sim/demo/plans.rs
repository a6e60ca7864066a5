//! What each demonstrator does next, planned from the ground truth when its last plan is done.

use super::{Demonstrator, Move, Pose};
use crate::rng::Rng;
use crate::sim::task::{CLOSED_RAD, Goal, Judge, Setup};
use crate::sim::world::build::HANDLE_RADIUS_MM;
use crate::sim::world::{Kind, World, wrap_angle};
use std::f32::consts::FRAC_PI_2;

/// Height the gripper travels at between objects, mm.
const TRAVEL_Z: f32 = 85.0;
/// Most plans a demonstrator makes before it gives up (and goes home).
const MAX_PLANS: u32 = 40;

/// Per-episode choices and counters.
pub(super) struct State {
    plans: u32,
    /// Task 3: which end of a face to push first (±1); task 5: sweep direction (±1).
    side: f32,
    /// Task 5: passes over the box per rub (1 or 2).
    passes: u32,
    /// Small offset of a pushing contact across the push, mm.
    jitter: f32,
    /// The episode's first grasp lands this far off its object, mm (0: it does not;
    /// [`Demonstrator::miss_first_grasp`]).
    miss_mm: f32,
    /// Which way off, radians (drawn per episode).
    miss_dir: f32,
    /// Moves of the missed grasp still in the queue (approach, descent and close; the grasp
    /// again after it is the demonstrator's lesson).
    missing: usize,
    /// The last grasp was missed on purpose: the next one starts low, from beside the
    /// object ([`in_at`] at [`RETRY_Z`]).
    retry_low: bool,
    /// Grasps come in low, at this height, mm ([`grasp_low`]; 0: from the travel height).
    low_mm: f32,
}

impl State {
    pub(super) fn new(rng: &mut Rng) -> State {
        State {
            plans: 0,
            side: if rng.uniform() < 0.5 { -1.0 } else { 1.0 },
            passes: 1 + u32::from(rng.uniform() < 0.5),
            jitter: (rng.uniform() as f32 - 0.5) * 6.0,
            // drawn last, so that the demonstrations without a miss stay as they were
            miss_dir: rng.uniform() as f32 * 2.0 * std::f32::consts::PI,
            miss_mm: 0.0,
            missing: 0,
            retry_low: false,
            low_mm: 0.0,
        }
    }

    /// Come in to every grasp low, at `mm` (0: from the travel height, as always).
    pub(super) fn approach_low(&mut self, mm: f32) {
        self.low_mm = mm;
    }

    /// Miss the episode's first grasp by `mm` (0: never).
    pub(super) fn miss_first_grasp(&mut self, mm: f32) {
        self.miss_mm = mm;
    }

    /// A move of the missed grasp is at the front of the queue.
    pub(super) fn missing(&self) -> bool {
        self.missing > 0
    }

    /// The front move is done (or the plan dropped: `all`).
    pub(super) fn popped(&mut self, all: bool) {
        self.missing = if all {
            0
        } else {
            self.missing.saturating_sub(1)
        };
    }
}

/// Moves of [`grasp_at`] before its final lift.
const GRASP_MOVES_BEFORE_LIFT: usize = 6;
/// Height the gripper moves at from a missed grasp to the object, mm: clear of the wrap
/// (8 mm) and the towel, low enough that the fingers and the object are side by side in
/// the picture (at the travel height one camera confuses the gripper's height with its
/// distance along the line of sight).
const RETRY_Z: f32 = 25.0;

/// How far from the centre of object `o` its footprint (what the magic grasp takes: the
/// fingertips' point inside it) reaches in the direction `u` (unit, table frame), mm.
fn footprint_reach(o: &crate::sim::world::State, u: [f32; 2]) -> f32 {
    let half = o.kind.grasp_half().unwrap_or([0.0, 0.0]);
    let (s, c) = o.yaw.sin_cos();
    let local = [c * u[0] + s * u[1], -s * u[0] + c * u[1]];
    let t = |h: f32, v: f32| {
        if v.abs() < 1e-6 {
            f32::INFINITY
        } else {
            h / v.abs()
        }
    };
    t(half[0], local[0]).min(t(half[1], local[1]))
}

/// How far beyond the edge of its object a low approach ([`grasp_low`]) comes down, mm.
const STAND_OFF_MM: f32 = 30.0;

/// The grasp of object `o` (down to `z`): from the travel height as always, or in low
/// ([`grasp_low`]) when the demonstrator approaches low; the episode's
/// first when it is to miss, `miss_mm` beyond the edge of its footprint and without the
/// lift (the miss counted from then on); the one after that miss, low from where it closed.
fn grasp(d: &mut Demonstrator, o: &crate::sim::world::State, z: f32) -> Vec<Move> {
    let (roll, at) = (d.now.roll, o.at);
    if d.state.retry_low {
        d.state.retry_low = false;
        // from a grasp closed beside the object: open while rising just clear of it, over
        // it, down — as a person teleoperating corrects a near miss
        return in_at(d, at, RETRY_Z.max(d.now.tip[2]), z, roll);
    }
    if d.state.miss_mm <= 0.0 {
        if d.state.low_mm > 0.0 {
            return grasp_low(d, o, z, roll);
        }
        return grasp_at(d, at, z, roll);
    }
    let u = dir(d.state.miss_dir);
    let off = add(at, u, footprint_reach(o, u) + d.state.miss_mm);
    d.state.miss_mm = 0.0;
    d.state.missing = GRASP_MOVES_BEFORE_LIFT;
    d.state.retry_low = true;
    let mut m = grasp_at(d, off, z, roll);
    m.truncate(GRASP_MOVES_BEFORE_LIFT);
    m
}

/// The grasp of `o` (down to `z`) come in low: at the travel height to [`STAND_OFF_MM`]
/// beyond the object's edge on the side the gripper comes from (the arm's side when it is
/// already over it), down to `low_mm`, in over the object at that height, down, close,
/// lift. Low, the fingers and the object are side by side in the picture, so where to stop
/// is seen rather than guessed through one camera's confusion of height with distance.
/// Where the gripper already is below the travel height within the stand-off (a policy
/// handed the arm back there), it comes in from where it is, opening as it goes.
fn grasp_low(d: &Demonstrator, o: &crate::sim::world::State, z: f32, roll: f32) -> Vec<Move> {
    let (fast, slow) = (d.style.speed, d.style.slow);
    let low = d.state.low_mm.max(z);
    let t = d.now.tip;
    let from = [t[0] - o.at[0], t[1] - o.at[1]];
    let len = from[0].hypot(from[1]);
    let u = if len > 1.0 {
        [from[0] / len, from[1] / len]
    } else {
        let r = o.at[0].hypot(o.at[1]).max(1.0);
        [-o.at[0] / r, -o.at[1] / r]
    };
    let reach = footprint_reach(o, u) + STAND_OFF_MM;
    let near = t[2] < TRAVEL_Z - 10.0 && len <= reach + 10.0;
    if near {
        return in_at(d, o.at, low, z, roll);
    }
    let start = add(o.at, u, reach);
    let mut m = vec![
        lift(d, d.now.open),
        Move::To(pose(start, TRAVEL_Z, roll, 30.0), fast),
        Move::To(pose(start, low, roll, 30.0), slow),
        Move::To(pose(o.at, low, roll, 30.0), slow),
    ];
    m.extend(close_on(d, o.at, z, roll));
    m
}

/// From where the gripper is: to height `h` opening, across to over `xy` at that height,
/// then [`close_on`] down to `z`.
fn in_at(d: &Demonstrator, xy: [f32; 2], h: f32, z: f32, roll: f32) -> Vec<Move> {
    let (slow, t) = (d.style.slow, d.now.tip);
    let mut m = vec![
        Move::To(pose([t[0], t[1]], h, roll, 30.0), slow),
        Move::To(pose(xy, h, roll, 30.0), slow),
    ];
    m.extend(close_on(d, xy, z, roll));
    m
}

/// From over `xy` open: down to `z`, pause, close (the magic grasp takes what is between
/// the fingers), lift to the travel height.
fn close_on(d: &Demonstrator, xy: [f32; 2], z: f32, roll: f32) -> [Move; 5] {
    let slow = d.style.slow;
    [
        Move::To(pose(xy, z, roll, 30.0), slow),
        Move::Wait(d.style.pause),
        Move::To(pose(xy, z, roll, 0.0), slow),
        Move::Wait(0.2),
        Move::To(pose(xy, TRAVEL_Z, roll, 0.0), slow),
    ]
}

fn pose(xy: [f32; 2], z: f32, roll: f32, open: f32) -> Pose {
    Pose {
        tip: [xy[0], xy[1], z],
        roll,
        open,
    }
}

fn add(a: [f32; 2], b: [f32; 2], k: f32) -> [f32; 2] {
    [a[0] + b[0] * k, a[1] + b[1] * k]
}

fn dir(a: f32) -> [f32; 2] {
    [a.cos(), a.sin()]
}

/// The next moves of `d`; none when the task is done or given up.
pub(super) fn plan(d: &mut Demonstrator, w: &World, j: &Judge, s: &Setup) -> Vec<Move> {
    d.state.plans += 1;
    if j.success(w) || d.state.plans > MAX_PLANS {
        return vec![];
    }
    let mut m = match s.goal {
        Goal::InPlate { wrap, plate } => pick_place(d, w, wrap, plate),
        Goal::Near {
            object,
            at,
            tolerance,
        } => push_to(d, w, object, at, tolerance * 0.4),
        Goal::Pose {
            object, at, yaw, ..
        } => push_box(d, w, object, at, yaw),
        Goal::PliersClosed { object, .. } => close_pliers(d, w, object),
        Goal::Rub { towel, block } => towel_rub(d, w, j, s, towel, block),
    };
    if m.is_empty() {
        // Nothing left to do but wait for the judge (a settling object).
        m.push(Move::Wait(0.5));
    }
    m
}

/// Up to the travel height where the gripper is.
fn lift(d: &Demonstrator, open: f32) -> Move {
    let t = d.now.tip;
    Move::To(
        pose([t[0], t[1]], TRAVEL_Z, d.now.roll, open),
        d.style.speed,
    )
}

/// Up to the travel height, over `xy` opening, then [`close_on`] down to `z`.
fn grasp_at(d: &Demonstrator, xy: [f32; 2], z: f32, roll: f32) -> Vec<Move> {
    let mut m = vec![
        lift(d, d.now.open),
        Move::To(pose(xy, TRAVEL_Z, roll, 30.0), d.style.speed),
    ];
    m.extend(close_on(d, xy, z, roll));
    m
}

/// Carry what is held to above `xy`, lower it to `z` and let go, then lift.
fn put_at(d: &Demonstrator, xy: [f32; 2], z: f32) -> Vec<Move> {
    let (fast, slow, roll) = (d.style.speed, d.style.slow, d.now.roll);
    vec![
        lift(d, 0.0),
        Move::To(pose(xy, TRAVEL_Z, roll, 0.0), fast),
        Move::To(pose(xy, z, roll, 0.0), slow),
        Move::Wait(d.style.pause * 0.5),
        Move::To(pose(xy, z, roll, 30.0), slow),
        Move::To(pose(xy, TRAVEL_Z, roll, 30.0), slow),
    ]
}

fn pick_place(d: &mut Demonstrator, w: &World, wrap: usize, plate: usize) -> Vec<Move> {
    let (a, p) = (w.state(wrap), w.state(plate));
    if w.held() == Some(wrap) {
        d.state.retry_low = false;
        return put_at(d, p.at, 35.0);
    }
    grasp(d, &a, 6.0)
}

/// One stroke pushing object `i` (round or boxy) towards `target`, closed fingers low.
fn push_to(d: &Demonstrator, w: &World, i: usize, target: [f32; 2], aim: f32) -> Vec<Move> {
    let o = w.state(i);
    let e = [target[0] - o.at[0], target[1] - o.at[1]];
    let len = e[0].hypot(e[1]);
    if len <= aim {
        return vec![];
    }
    let u = [e[0] / len, e[1] / len];
    let radius = match o.kind {
        Kind::Plate { radius } => radius,
        _ => 40.0,
    };
    let side = [-u[1], u[0]];
    let contact = add(add(o.at, u, -(radius + 4.0)), side, d.state.jitter);
    let stroke = len.min(110.0);
    stroke_along(d, contact, u, stroke, 9.0)
}

/// Approach `contact` from behind along `u`, push `stroke` mm, back off and lift.
fn stroke_along(
    d: &Demonstrator,
    contact: [f32; 2],
    u: [f32; 2],
    stroke: f32,
    z: f32,
) -> Vec<Move> {
    let (fast, slow) = (d.style.speed, d.style.slow);
    let pre = add(contact, u, -16.0);
    let end = add(contact, u, stroke);
    let back = add(end, u, -8.0);
    vec![
        lift(d, 0.0),
        Move::To(pose(pre, TRAVEL_Z, 0.0, 0.0), fast),
        Move::To(pose(pre, z, 0.0, 0.0), slow),
        Move::To(pose(end, z, 0.0, 0.0), slow * 0.8),
        Move::To(pose(back, z, 0.0, 0.0), slow),
        Move::To(pose(back, TRAVEL_Z, 0.0, 0.0), slow),
    ]
}

fn push_box(d: &Demonstrator, w: &World, i: usize, target: [f32; 2], yaw: f32) -> Vec<Move> {
    let b = w.state(i);
    let Kind::Block { half, .. } = b.kind else {
        return vec![];
    };
    let ex = dir(b.yaw);
    let ey = [-ex[1], ex[0]];
    // The box is symmetric under half a turn.
    let dyaw = wrap_angle(2.0 * (b.yaw - yaw)) / 2.0;
    let e = [target[0] - b.at[0], target[1] - b.at[1]];
    if dyaw.abs() > 7f32.to_radians() {
        // Push a long face near one end: inward at +ey with the end at u turns the box by
        // −u, at −ey by +u. Of the two ways, prefer the one that also pushes towards the
        // target; this episode's `side` breaks ties.
        let want = -dyaw.signum();
        let options = [(1.0f32, -want), (-1.0, want)];
        let score = |(n, _): &(f32, f32)| -(n * (ey[0] * e[0] + ey[1] * e[1]));
        let (n, s) = if (score(&options[0]) - score(&options[1])).abs() < 10.0 {
            if d.state.side > 0.0 {
                options[0]
            } else {
                options[1]
            }
        } else if score(&options[0]) > score(&options[1]) {
            options[0]
        } else {
            options[1]
        };
        let q = add(add(b.at, ex, s * 0.75 * half[0]), ey, n * half[1]);
        let inward = [-ey[0] * n, -ey[1] * n];
        let stroke = (dyaw.abs() * 0.75 * half[0]).clamp(8.0, 30.0);
        return stroke_along(d, add(q, inward, -4.0), inward, stroke, 20.0);
    }
    if e[0].hypot(e[1]) <= 8.0 {
        return vec![];
    }
    // Push the face whose inward direction points most along the way to the target.
    let faces = [
        (ex, half[0]),
        ([-ex[0], -ex[1]], half[0]),
        (ey, half[1]),
        ([-ey[0], -ey[1]], half[1]),
    ];
    let (n, h) = faces
        .into_iter()
        .max_by(|(a, _), (b, _)| {
            let s = |n: [f32; 2]| -(n[0] * e[0] + n[1] * e[1]);
            s(*a).total_cmp(&s(*b))
        })
        .unwrap_or((ex, half[0]));
    let inward = [-n[0], -n[1]];
    let along = inward[0] * e[0] + inward[1] * e[1];
    let q = add(b.at, n, h + 4.0);
    stroke_along(d, q, inward, along.clamp(4.0, 60.0), 20.0)
}

fn close_pliers(d: &Demonstrator, w: &World, i: usize) -> Vec<Move> {
    let p = w.state(i);
    let (fast, slow) = (d.style.speed, d.style.slow);
    let axis = dir(p.yaw);
    // Squeeze the handles behind the hinge, the fingers across the pliers: 55 mm behind
    // when they are nearly shut, nearer the hinge while they are wide open, so that the
    // fingers (32 mm apart at most) fit around both handles.
    let spread = (p.open / 2.0).sin().max(1e-3);
    let behind = ((12.0 - HANDLE_RADIUS_MM) / spread).clamp(20.0, 55.0);
    let at = add(p.at, axis, -behind);
    let roll = d.roll_for(at, p.yaw + FRAC_PI_2);
    // Then turn them (about the squeeze) to the nearest border direction the wrist can reach.
    let nearest = (p.yaw / FRAC_PI_2).round() * FRAC_PI_2;
    let turn = [nearest, nearest + FRAC_PI_2, nearest - FRAC_PI_2]
        .into_iter()
        .map(|a| wrap_angle(a - p.yaw))
        .find(|t| (-1.1..=1.55).contains(&(roll - t)))
        .unwrap_or(0.0);
    if p.open <= CLOSED_RAD && turn.abs() < 4f32.to_radians() {
        return vec![];
    }
    // Turn them only once they are shut (a half-open pair would spring apart).
    let turn = if p.open <= CLOSED_RAD { turn } else { 0.0 };
    // Shut handles are 20 mm across: squeeze to that (no further: pressing them past
    // shut against the hinge stores energy that springs them open on release).
    let (z, squeeze) = (6.0, 20.5);
    let mut m = vec![
        lift(d, 32.0),
        Move::To(pose(at, TRAVEL_Z, roll, 32.0), fast),
        Move::To(pose(at, z, roll, 32.0), slow),
        Move::Wait(d.style.pause),
        Move::To(pose(at, z, roll, squeeze), slow),
        Move::Wait(0.3),
    ];
    if turn != 0.0 {
        // Shut: grip them firmly enough to turn them with the wrist.
        m.push(Move::To(pose(at, z, roll, 15.0), slow));
        m.push(Move::To(pose(at, z, roll - turn, 15.0), slow));
        m.push(Move::Wait(0.2));
    }
    m.push(Move::To(pose(at, z, roll - turn, 32.0), slow));
    m.push(Move::To(pose(at, TRAVEL_Z, roll - turn, 32.0), slow));
    m
}

fn towel_rub(
    d: &mut Demonstrator,
    w: &World,
    j: &Judge,
    s: &Setup,
    towel: usize,
    block: usize,
) -> Vec<Move> {
    let (t, b) = (w.state(towel), w.state(block));
    let rub = j.rub();
    let held = w.held() == Some(towel);
    if !held {
        // Not picked yet, dropped, or let go over the box: take it (again).
        return grasp(d, &t, 3.0);
    }
    d.state.retry_low = false;
    if rub.rubbed {
        // Put it back where it came from (away from the box).
        return put_at(d, s.objects[towel].at, 18.0);
    }
    let Kind::Block { half, height } = b.kind else {
        return vec![];
    };
    let e = dir(b.yaw);
    let k = d.state.side * (half[0] + 45.0);
    let (a, z) = (add(b.at, e, -k), height + 12.0);
    let c = add(b.at, e, k);
    let (fast, slow, roll) = (d.style.speed, d.style.slow, d.now.roll);
    let mut m = vec![
        lift(d, 0.0),
        Move::To(pose(a, TRAVEL_Z, roll, 0.0), fast),
        Move::To(pose(a, z, roll, 0.0), slow),
    ];
    let mut last = a;
    for pass in 0..d.state.passes {
        last = if pass % 2 == 0 { c } else { a };
        m.push(Move::To(pose(last, z, roll, 0.0), slow));
    }
    m.push(Move::To(pose(last, TRAVEL_Z, roll, 0.0), slow));
    m
}
