//! The paper's five tasks on the simulated table: what is on it, where it must go, and
//! the test that tells success from failure.
//!
//! Numbered and named as in the paper (and in the default bundle's one-hot order):
//!
//! | # | name | objects | success | limit |
//! |---|---|---|---|---|
//! | 1 | `pick_place` | bubble wrap, small plate | the wrap rests in the plate: not held, its centre within the plate's radius − the wrap's half side | 45 s |
//! | 2 | `push_plate` | round plate | inside the marked circle (radius = the plate's + 2 cm) on the left of the table | 60 s |
//! | 3 | `push_box` | large box | within the marked outline + 2 cm in each direction and 20° near the base | 60 s |
//! | 4 | `close_pliers` | open pliers, handles towards the base | closed (halves within [`CLOSED_RAD`]) and within 10° of parallel to a table border | 60 s |
//! | 5 | `towel_rub` | towel, screwdriver box | picked up, passed over the whole top of the box, put back on the table — in that order | 75 s |
//!
//! [`Setup::new`] draws the initial poses from a seed (uniform within reach: between 18 and
//! 27 cm from the base, within the base's turn), and the targets as tape marks on the
//! table. [`Judge`] follows an episode and says whether it has succeeded.

mod judge;

pub use judge::{Approach, Judge};

use super::world::{Kind, Spec};
use crate::rng::Rng;
use std::f32::consts::PI;
use std::time::Duration;

/// The halves of closed pliers are within this angle of each other, radians (4°).
pub const CLOSED_RAD: f32 = 0.07;

/// One of the paper's tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Task {
    /// T1: pick up a small bubble wrap and put it into a small plate.
    PickPlace,
    /// T2: push a round plate to a marked area on the left of the table.
    PushPlate,
    /// T3: push a large box to a marked position and orientation near the base.
    PushBox,
    /// T4: close open pliers and orient them parallel to a table border.
    ClosePliers,
    /// T5: pick up a towel, rub a small box with it, put it back on the table.
    TowelRub,
}

impl Task {
    /// All five, in the paper's order.
    pub const ALL: [Task; 5] = [
        Task::PickPlace,
        Task::PushPlate,
        Task::PushBox,
        Task::ClosePliers,
        Task::TowelRub,
    ];

    /// The task numbered `n` (1..=5).
    pub fn from_number(n: usize) -> Option<Task> {
        n.checked_sub(1).and_then(|i| Task::ALL.get(i)).copied()
    }
    /// Its number, 1..=5.
    pub fn number(self) -> usize {
        self as usize + 1
    }
    /// Its index in the model's one-hot task vector (0-based).
    pub fn index(self) -> usize {
        self as usize
    }
    /// Its name, as in the default bundle's manifest.
    pub fn name(self) -> &'static str {
        match self {
            Task::PickPlace => "pick_place",
            Task::PushPlate => "push_plate",
            Task::PushBox => "push_box",
            Task::ClosePliers => "close_pliers",
            Task::TowelRub => "towel_rub",
        }
    }
    /// What an episode of the task can reach on the way to success, in order: the first is
    /// "nothing", the last the success test holding (if only for a moment: a success must
    /// hold it while the objects settle). [`Judge::reached`] indexes it; `armpilot eval`
    /// counts its failures by the furthest they got.
    pub fn milestones(self) -> &'static [&'static str] {
        match self {
            Task::PickPlace => &[
                "nothing",
                "took the wrap",
                "carried it over the plate",
                "left it in the plate",
            ],
            Task::PushPlate => &[
                "nothing",
                "moved the plate",
                "pushed it half way",
                "pushed it into the circle",
            ],
            Task::PushBox => &[
                "nothing",
                "moved the box",
                "pushed it half way",
                "pushed it into the outline",
                "turned it to the outline",
            ],
            Task::ClosePliers => &[
                "nothing",
                "moved the pliers",
                "closed them",
                "closed and squared them",
            ],
            Task::TowelRub => &[
                "nothing",
                "took the towel",
                "rubbed part of the box",
                "rubbed all of it",
                "put the towel back",
            ],
        }
    }
    /// The paper's time limit for one trial.
    pub fn time_limit(self) -> Duration {
        Duration::from_secs(match self {
            Task::PickPlace => 45,
            Task::PushPlate | Task::PushBox | Task::ClosePliers => 60,
            Task::TowelRub => 75,
        })
    }
}

/// A tape mark on the table (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mark {
    /// A circle of tape.
    Circle {
        /// Centre, mm.
        at: [f32; 2],
        /// Radius, mm.
        radius: f32,
    },
    /// A rectangle of tape.
    Rect {
        /// Centre, mm.
        at: [f32; 2],
        /// Half length and half width, mm.
        half: [f32; 2],
        /// Rotation, radians.
        yaw: f32,
    },
}

/// Where things must end up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Goal {
    /// Object `wrap` resting in object `plate`.
    InPlate {
        /// The wrap's index.
        wrap: usize,
        /// The plate's index.
        plate: usize,
    },
    /// Object `object`'s centre within `tolerance` of `at`.
    Near {
        /// The object's index.
        object: usize,
        /// Target centre, mm.
        at: [f32; 2],
        /// Largest distance, mm.
        tolerance: f32,
    },
    /// Object `object` within `tolerance` mm in each direction of `at` (in the target's
    /// frame) and within `yaw_tolerance` of `yaw` (a box is the same turned half a turn).
    Pose {
        /// The object's index.
        object: usize,
        /// Target centre, mm.
        at: [f32; 2],
        /// Target yaw, radians.
        yaw: f32,
        /// Largest offset along each of the target's axes, mm.
        tolerance: f32,
        /// Largest yaw error, radians.
        yaw_tolerance: f32,
    },
    /// Pliers `object` closed and parallel to a table border within `yaw_tolerance`.
    PliersClosed {
        /// The pliers' index.
        object: usize,
        /// Largest angle to the nearest border direction, radians.
        yaw_tolerance: f32,
    },
    /// Towel `towel` picked up, passed over the whole top of box `block`, put back.
    Rub {
        /// The towel's index.
        towel: usize,
        /// The box's index.
        block: usize,
    },
}

/// One trial of a task: the objects' initial poses, the marks, the goal.
#[derive(Debug, Clone, PartialEq)]
pub struct Setup {
    /// The task.
    pub task: Task,
    /// What stands on the table at the start.
    pub objects: Vec<Spec>,
    /// Tape marks drawn on the table.
    pub marks: Vec<Mark>,
    /// The success test's target.
    pub goal: Goal,
}

/// A point `r` mm from the base at bearing `a` radians.
fn polar(r: f32, a: f32) -> [f32; 2] {
    [r * a.cos(), r * a.sin()]
}

fn spec(kind: Kind, at: [f32; 2], yaw: f32) -> Spec {
    Spec {
        kind,
        at,
        yaw,
        open: 0.0,
    }
}

impl Setup {
    /// The trial of `task` drawn from `seed` (the same seed gives the same trial).
    pub fn new(task: Task, seed: u64) -> Setup {
        let mut rng = Rng::new(seed ^ (task.number() as u64).wrapping_mul(0x9E37_79B9));
        let mut u = |lo: f32, hi: f32| lo + (hi - lo) * rng.uniform() as f32;
        let deg = PI / 180.0;
        match task {
            Task::PickPlace => {
                // Wrap and plate on either side, at least 40° of base turn apart.
                let (a, b) = (u(-55.0, -10.0) * deg, u(10.0, 55.0) * deg);
                let (wa, pa) = if u(0.0, 1.0) < 0.5 { (a, b) } else { (b, a) };
                let wrap = spec(
                    Kind::Wrap { half: 20.0 },
                    polar(u(185.0, 260.0), wa),
                    u(-PI, PI),
                );
                let plate = spec(
                    Kind::Plate { radius: 55.0 },
                    polar(u(190.0, 250.0), pa),
                    0.0,
                );
                Setup {
                    task,
                    objects: vec![wrap, plate],
                    marks: vec![],
                    goal: Goal::InPlate { wrap: 0, plate: 1 },
                }
            }
            Task::PushPlate => {
                let radius = 60.0;
                let target = polar(u(230.0, 260.0), u(48.0, 58.0) * deg);
                let plate = spec(
                    Kind::Plate { radius },
                    polar(u(200.0, 245.0), u(-35.0, 15.0) * deg),
                    0.0,
                );
                Setup {
                    task,
                    objects: vec![plate],
                    marks: vec![Mark::Circle {
                        at: target,
                        radius: radius + 20.0,
                    }],
                    goal: Goal::Near {
                        object: 0,
                        at: target,
                        tolerance: 20.0,
                    },
                }
            }
            Task::PushBox => {
                let half = [50.0, 32.0];
                let side = if u(0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
                let at = polar(u(205.0, 235.0), side * u(30.0, 50.0) * deg);
                let block = spec(Kind::Block { half, height: 50.0 }, at, u(-40.0, 40.0) * deg);
                let (target, yaw) = ([200.0, 0.0], 0.0);
                Setup {
                    task,
                    objects: vec![block],
                    marks: vec![Mark::Rect {
                        at: target,
                        half: [half[0] + 20.0, half[1] + 20.0],
                        yaw,
                    }],
                    goal: Goal::Pose {
                        object: 0,
                        at: target,
                        yaw,
                        tolerance: 20.0,
                        yaw_tolerance: 20.0 * deg,
                    },
                }
            }
            Task::ClosePliers => {
                // The head points away from the base (handles nearer it), give or take 40°.
                let bearing = u(-45.0, 45.0) * deg;
                let at = polar(u(235.0, 265.0), bearing);
                let mut pliers = spec(Kind::Pliers, at, bearing + u(-40.0, 40.0) * deg);
                pliers.open = u(0.35, 0.5);
                Setup {
                    task,
                    objects: vec![pliers],
                    marks: vec![],
                    goal: Goal::PliersClosed {
                        object: 0,
                        yaw_tolerance: 10.0 * deg,
                    },
                }
            }
            Task::TowelRub => {
                let (a, b) = (u(-50.0, -20.0) * deg, u(20.0, 50.0) * deg);
                let (ta, ba) = if u(0.0, 1.0) < 0.5 { (a, b) } else { (b, a) };
                let towel = spec(
                    Kind::Towel { half: [55.0, 40.0] },
                    polar(u(195.0, 245.0), ta),
                    u(-0.5, 0.5) + ta,
                );
                let block = spec(
                    Kind::Block {
                        half: [40.0, 18.0],
                        height: 28.0,
                    },
                    polar(u(200.0, 240.0), ba),
                    ba + PI / 2.0 + u(-0.4, 0.4),
                );
                Setup {
                    task,
                    objects: vec![towel, block],
                    marks: vec![],
                    goal: Goal::Rub { towel: 0, block: 1 },
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
