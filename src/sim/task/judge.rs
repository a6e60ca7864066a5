//! The success tests: [`Judge`] follows an episode's world and says whether the task is
//! done, and how far a failed episode got (its furthest milestone, [`Task::milestones`]).
//!
//! [`Task::milestones`]: super::Task::milestones

use super::{CLOSED_RAD, Goal, Setup};
use crate::servo::kinematics::ArmPoints;
use crate::sim::world::{GRASP_REACH_MM, Kind, PHYSICS_HZ, Spec, State, World, wrap_angle};

/// An object has moved once its centre is this far from where it started, mm.
const MOVED_MM: f32 = 10.0;
/// … or it has turned this far (radians, 5°), or the pliers' halves this far (radians).
const MOVED_RAD: f32 = 0.087;

/// Points across the box top that the towel must pass over (length × width).
const RUB_GRID: [usize; 2] = [8, 3];

/// How far the rub has got (task 5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RubProgress {
    /// The towel has been picked up.
    pub picked: bool,
    /// Which points of the box top the held towel has passed over.
    pub covered: [[bool; RUB_GRID[1]]; RUB_GRID[0]],
    /// Every point has been covered (after `picked`).
    pub rubbed: bool,
}

impl RubProgress {
    /// Points of the box top covered so far.
    pub fn covered_count(&self) -> usize {
        self.covered.iter().flatten().filter(|c| **c).count()
    }
    /// Points in all.
    pub const POINTS: usize = RUB_GRID[0] * RUB_GRID[1];
}

/// Follows one episode (call [`Judge::observe`] after every physics step).
#[derive(Debug, Clone)]
pub struct Judge {
    goal: Goal,
    rub: RubProgress,
    /// The goal's object as it started (T1: the wrap, T5: the towel).
    start: Spec,
    /// Its distance to the target at the start (T2, T3), mm.
    start_dist: f32,
    /// The furthest milestone reached so far (an index into `Task::milestones`).
    reached: u8,
    /// Physics steps observed, and the step (from 0) at which `reached` was first reached.
    steps: u32,
    reached_step: u32,
    /// The goal's object (T1: the wrap, T5: the towel, else what is pushed or closed).
    object: usize,
    /// The point between the fingertips at the last step, mm.
    tip: [f32; 3],
    /// Where the gripper came: see [`Approach`].
    approach: Approach,
}

/// How near the gripper came to the goal's object (T1: the wrap, T2: the plate, T3: the
/// box, T4: the pliers, T5: the towel), horizontally, from the point between the
/// fingertips to the object's centre, mm. `None`: it never did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Approach {
    /// The least distance while the fingertips were low enough to take or push it (at most
    /// the grasp's reach above its top).
    pub low_mm: Option<f32>,
    /// The least distance at a moment the fingers closed (through the grasp's opening)
    /// that low: where a grasp was tried.
    pub closed_mm: Option<f32>,
    /// That grasp's offset from the object's centre, mm: along the reach (the direction
    /// from the base to the object; positive: beyond it) and across it (positive: the base
    /// turned past it, further from straight ahead; negative: short of it).
    pub closed_offset_mm: Option<[f32; 2]>,
    /// Where the object's centre was at that grasp, mm, in the arm's frame (x straight
    /// ahead, y to the left): with the offset, where the fingertips were.
    pub closed_object_mm: Option<[f32; 2]>,
    /// How fast the point between the fingertips moved at that grasp, mm/s (3-D): closing
    /// on the move or at rest.
    pub closed_speed_mm_s: Option<f32>,
    /// How many times the fingers closed (from open, through the grasp's opening) that low
    /// and within [`GRASP_COUNT_MM`] of the object: grasps tried, a second one after a
    /// miss.
    pub grasps: u32,
}

/// How near the object's centre a close counts as a grasp tried ([`Approach::grasps`]),
/// mm: a grasp that takes the wrap closes within 20–28 mm of it, the policies' misses
/// have been 20–60 mm off.
pub const GRASP_COUNT_MM: f32 = 80.0;

fn least(a: Option<f32>, d: f32) -> Option<f32> {
    Some(a.map_or(d, |a| a.min(d)))
}

/// `p` in the frame of a body at `at` turned by `yaw`.
fn local(p: [f32; 2], at: [f32; 2], yaw: f32) -> [f32; 2] {
    let (s, c) = yaw.sin_cos();
    let (dx, dy) = (p[0] - at[0], p[1] - at[1]);
    [c * dx + s * dy, -s * dx + c * dy]
}

/// Whether the towel (state `t`) covers `p`.
fn towel_covers(t: &State, p: [f32; 2]) -> bool {
    let Kind::Towel { half } = t.kind else {
        return false;
    };
    let q = local(p, t.at, t.yaw);
    q[0].abs() <= half[0] && q[1].abs() <= half[1]
}

/// Whether `p` is over the top of the block (state `b`).
fn over_block(b: &State, p: [f32; 2]) -> bool {
    let Kind::Block { half, .. } = b.kind else {
        return false;
    };
    let q = local(p, b.at, b.yaw);
    q[0].abs() <= half[0] && q[1].abs() <= half[1]
}

impl Judge {
    /// A judge for `setup`'s goal.
    pub fn new(setup: &Setup) -> Judge {
        let (object, target) = match setup.goal {
            Goal::InPlate { wrap, .. } => (wrap, None),
            Goal::Near { object, at, .. } | Goal::Pose { object, at, .. } => (object, Some(at)),
            Goal::PliersClosed { object, .. } => (object, None),
            Goal::Rub { towel, .. } => (towel, None),
        };
        let start = setup.objects[object];
        Judge {
            goal: setup.goal,
            rub: RubProgress::default(),
            start,
            start_dist: target.map_or(0.0, |t| dist(start.at, t)),
            reached: 0,
            steps: 0,
            reached_step: 0,
            object,
            tip: [f32::NAN; 3],
            approach: Approach::default(),
        }
    }

    /// How near the gripper has come to the goal's object.
    pub fn approach(&self) -> Approach {
        self.approach
    }

    /// The furthest milestone the episode has reached: an index into the task's
    /// [`Task::milestones`](super::Task::milestones) (the last one: the success test held,
    /// if only for a moment).
    pub fn reached(&self) -> u8 {
        self.reached
    }

    /// When the episode first reached [`reached`](Self::reached), seconds from its start
    /// (`None` while it has reached nothing). A failure that got there early spent the rest
    /// of its time stuck there: no faster policy would have passed it.
    pub fn reached_at_s(&self) -> Option<f32> {
        (self.reached > 0).then(|| self.reached_step as f32 / PHYSICS_HZ as f32)
    }

    /// The rub's progress (task 5; all false for the others).
    pub fn rub(&self) -> RubProgress {
        self.rub
    }

    /// Follow what happens in the step that put the arm at `arm`: task 5's order of events,
    /// every task's milestones, where the gripper came.
    pub fn observe(&mut self, w: &World, arm: &ArmPoints) {
        self.follow_rub(w);
        // Stamped as the episode stamps a success: at the start of the step that showed it.
        let now = self.milestone_now(w);
        if now > self.reached {
            self.reached = now;
            self.reached_step = self.steps;
        }
        self.steps = self.steps.saturating_add(1);
        let s = w.state(self.object);
        if arm.tip[2] <= s.kind.height() + GRASP_REACH_MM {
            let d = dist([arm.tip[0], arm.tip[1]], s.at);
            self.approach.low_mm = least(self.approach.low_mm, d);
            if w.fingers_closed() && d <= GRASP_COUNT_MM {
                self.approach.grasps += 1;
            }
            if w.fingers_closed() && self.approach.closed_mm.is_none_or(|c| d < c) {
                self.approach.closed_mm = Some(d);
                // u along the reach, v across it, turned away from straight ahead (+x)
                let r = s.at[0].hypot(s.at[1]).max(1.0);
                let side = if s.at[1] < 0.0 { -1.0 } else { 1.0 };
                let (u, v) = (
                    [s.at[0] / r, s.at[1] / r],
                    [-side * s.at[1] / r, side * s.at[0] / r],
                );
                let off = [arm.tip[0] - s.at[0], arm.tip[1] - s.at[1]];
                let step = [0, 1, 2].map(|i| arm.tip[i] - self.tip[i]);
                let speed = step.iter().map(|d| d * d).sum::<f32>().sqrt() * PHYSICS_HZ as f32;
                self.approach.closed_speed_mm_s = speed.is_finite().then_some(speed);
                self.approach.closed_offset_mm =
                    Some([off[0] * u[0] + off[1] * u[1], off[0] * v[0] + off[1] * v[1]]);
                self.approach.closed_object_mm = Some(s.at);
            }
        }
        self.tip = arm.tip;
    }

    /// The milestone the world shows now (see `Task::milestones` for each task's list).
    fn milestone_now(&self, w: &World) -> u8 {
        let done = self.success(w);
        match self.goal {
            Goal::InPlate { wrap, plate } => {
                let (a, p) = (w.state(wrap), w.state(plate));
                let (Kind::Wrap { half }, Kind::Plate { radius }) = (a.kind, p.kind) else {
                    return 0;
                };
                let over = a.held && dist(a.at, p.at) <= radius - half;
                first_of(&[done, over, a.held])
            }
            Goal::Near { object, at, .. } => {
                let s = w.state(object);
                let half_way = dist(s.at, at) <= 0.5 * self.start_dist;
                first_of(&[done, half_way, self.moved(&s)])
            }
            Goal::Pose {
                object,
                at,
                yaw,
                tolerance,
                ..
            } => {
                let s = w.state(object);
                let q = local(s.at, at, yaw);
                let placed = q[0].abs() <= tolerance && q[1].abs() <= tolerance;
                let half_way = dist(s.at, at) <= 0.5 * self.start_dist;
                first_of(&[done, placed, half_way, self.moved(&s)])
            }
            Goal::PliersClosed { object, .. } => {
                let s = w.state(object);
                first_of(&[done, s.open <= CLOSED_RAD, self.moved(&s)])
            }
            Goal::Rub { .. } => first_of(&[
                done,
                self.rub.rubbed,
                self.rub.covered_count() > 0,
                self.rub.picked,
            ]),
        }
    }

    /// Whether the goal's object has left its start: moved, turned, or (pliers) closed some.
    fn moved(&self, s: &State) -> bool {
        dist(s.at, self.start.at) > MOVED_MM
            || wrap_angle(s.yaw - self.start.yaw).abs() > MOVED_RAD
            || (s.open - self.start.open).abs() > MOVED_RAD
    }

    fn follow_rub(&mut self, w: &World) {
        let Goal::Rub { towel, block } = self.goal else {
            return;
        };
        let t = w.state(towel);
        if !t.held {
            return;
        }
        self.rub.picked = true;
        let b = w.state(block);
        let Kind::Block { half, height } = b.kind else {
            return;
        };
        // Rubbing: the towel's underside within a few cm of the box top.
        if !(height - 10.0..=height + 30.0).contains(&t.lift) {
            return;
        }
        let (s, c) = b.yaw.sin_cos();
        for (i, row) in self.rub.covered.iter_mut().enumerate() {
            for (j, cell) in row.iter_mut().enumerate() {
                let u = ((i as f32 + 0.5) / RUB_GRID[0] as f32 * 2.0 - 1.0) * half[0];
                let v = ((j as f32 + 0.5) / RUB_GRID[1] as f32 * 2.0 - 1.0) * half[1];
                let p = [b.at[0] + c * u - s * v, b.at[1] + s * u + c * v];
                *cell |= towel_covers(&t, p);
            }
        }
        if self.rub.covered_count() == RubProgress::POINTS {
            self.rub.rubbed = true;
        }
    }

    /// Whether the task has succeeded in `w` now.
    pub fn success(&self, w: &World) -> bool {
        match self.goal {
            Goal::InPlate { wrap, plate } => {
                let (a, p) = (w.state(wrap), w.state(plate));
                let (Kind::Wrap { half }, Kind::Plate { radius }) = (a.kind, p.kind) else {
                    return false;
                };
                !a.held && dist(a.at, p.at) <= radius - half
            }
            Goal::Near {
                object,
                at,
                tolerance,
            } => {
                let s = w.state(object);
                !s.held && dist(s.at, at) <= tolerance
            }
            Goal::Pose {
                object,
                at,
                yaw,
                tolerance,
                yaw_tolerance,
            } => {
                let s = w.state(object);
                let q = local(s.at, at, yaw);
                // A box turned half a turn fills the same outline.
                let dyaw = wrap_angle(2.0 * (s.yaw - yaw)).abs() / 2.0;
                q[0].abs() <= tolerance && q[1].abs() <= tolerance && dyaw <= yaw_tolerance
            }
            Goal::PliersClosed {
                object,
                yaw_tolerance,
            } => {
                let s = w.state(object);
                // Parallel to a border: the axis is a multiple of 90° (either direction).
                let off = wrap_angle(4.0 * s.yaw).abs() / 4.0;
                s.open <= CLOSED_RAD && off <= yaw_tolerance && !s.held
            }
            Goal::Rub { towel, block } => {
                let (t, b) = (w.state(towel), w.state(block));
                self.rub.rubbed && !t.held && t.lift == 0.0 && !over_block(&b, t.at)
            }
        }
    }
}

/// The milestone of the first test that holds, the tests listed from the last milestone
/// down (`[done, …, first]`): `len` for the first, 0 when none holds.
fn first_of(tests: &[bool]) -> u8 {
    tests
        .iter()
        .position(|t| *t)
        .map_or(0, |i| (tests.len() - i) as u8)
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}
