//! The success tests: [`Judge`] follows an episode's world and says whether the task is done.

use super::{CLOSED_RAD, Goal, Setup};
use crate::sim::world::{Kind, State, World, wrap_angle};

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
        Judge {
            goal: setup.goal,
            rub: RubProgress::default(),
        }
    }

    /// The rub's progress (task 5; all false for the others).
    pub fn rub(&self) -> RubProgress {
        self.rub
    }

    /// Follow what happens (only task 5 has an order of events to follow).
    pub fn observe(&mut self, w: &World) {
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

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}
