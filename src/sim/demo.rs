//! Scripted demonstrators: the teachers of the paper's tasks in the simulator.
//!
//! Each demonstrator sees the simulator's ground truth (the objects' poses, the judge's
//! progress) and moves the gripper like a person teleoperating the arm would: it plans a
//! few moves of the end effector (tip position, wrist roll, opening) from what it sees,
//! follows them at its own pace, and plans again when they are done — so a push that
//! overshoots or a grasp that slips is corrected on the next plan. It is called at the
//! demonstration rate (30 Hz, as the paper recorded) and answers with pulses through the
//! one inverse kinematics ([`crate::servo::ik`]), which the episode sends through the
//! safety stage and the SSC-32U protocol like any command.
//!
//! Demonstrations vary the way the paper's did: each episode draws its own speed, its
//! pauses before a grasp, and where there is more than one way (push the box at either
//! end, approach the towel from either side, rub once or twice) which way. When the task
//! is done the arm returns to its home pose.
//!
//! For teaching a policy what to do after a miss, [`Demonstrator::miss_first_grasp`]
//! makes the episode's first grasp come down beside its object on purpose; the object is
//! still on the table, so the next plan grasps it again — from where the fingers closed,
//! low, just clear of the object. The miss's ticks are reported
//! ([`Demonstrator::missed_last`]) for a dataset to flag.
//!
//! [`Demonstrator::approach_low`] makes every grasp come in low instead of straight down
//! from the travel height: down beside the object first, then over it at a few cm — what
//! a person teleoperating through one camera does to see where the fingers are.

mod plans;

use super::task::{Judge, Setup, Task};
use super::world::World;
use crate::rng::Rng;
use crate::servo::ik::Target;
use crate::servo::kinematics::ArmModel;
use std::collections::VecDeque;
use std::f32::consts::PI;

/// Where the gripper should be: tip position (mm), wrist roll (rad), opening (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Point between the fingertips, mm.
    pub tip: [f32; 3],
    /// Wrist roll, radians (0: fingers open across the arm's plane).
    pub roll: f32,
    /// Gap between the fingers, mm.
    pub open: f32,
}

/// One step of a plan.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Move {
    /// Go to the pose at `speed` mm/s (the roll and the fingers at their own rates).
    To(Pose, f32),
    /// Stay for this many seconds.
    Wait(f32),
}

/// How this episode's demonstrator moves (drawn per episode).
#[derive(Debug, Clone, Copy)]
struct Style {
    /// Travel speed, mm/s.
    speed: f32,
    /// Slower speed near objects, mm/s.
    slow: f32,
    /// Pause before closing on an object, s.
    pause: f32,
}

/// A scripted demonstrator for one episode (see the module docs).
pub struct Demonstrator {
    task: Task,
    model: ArmModel,
    style: Style,
    queue: VecDeque<Move>,
    now: Pose,
    state: plans::State,
    home: [f32; 6],
    pulses: [f32; 6],
    /// Pulses the arm was left at minus the demonstrator's own for the same pose (its
    /// inverse kinematics may reach the tip another way), added to its commands and
    /// shrinking to zero at [`CATCH_UP_SPEED`] after [`Demonstrator::resume_from`].
    offset: [f32; 6],
    homing: bool,
    finished: bool,
    /// The last tick's command was part of a grasp missed on purpose.
    missed: bool,
    /// Ticks whose pose the inverse kinematics could not reach (the arm held).
    pub unreachable: u32,
}

/// Roll speed, rad/s, and finger speed, mm/s.
const ROLL_SPEED: f32 = 1.2;
const FINGER_SPEED: f32 = 30.0;
/// Pulse speed of the final return home, µs/s.
const HOME_SPEED: f32 = 500.0;
/// How fast, µs/s a joint, a demonstrator that took the arm back moves from the joints it
/// was left at onto its own way of holding the same pose (about 0.25 s for the wrist's
/// 120 µs of a typical handover).
const CATCH_UP_SPEED: f32 = 500.0;

impl Demonstrator {
    /// A demonstrator for `task` drawn from `seed`; the arm is at `pulses` (JOINT_NAMES
    /// order, its home) and `model` is its calibration.
    pub fn new(task: Task, seed: u64, model: ArmModel, pulses: [f32; 6]) -> Demonstrator {
        let mut rng = Rng::new(seed.wrapping_mul(0xA24B_AED4_963E_E407) ^ 0x5EED);
        let speed = 70.0 + 60.0 * rng.uniform() as f32;
        let style = Style {
            speed,
            slow: 0.45 * speed,
            pause: 0.2 + 0.6 * rng.uniform() as f32,
        };
        let state = plans::State::new(&mut rng);
        Demonstrator {
            task,
            model,
            style,
            queue: VecDeque::new(),
            now: Pose {
                tip: [200.0, 0.0, 150.0],
                roll: 0.0,
                open: 0.0,
            },
            state,
            home: pulses,
            pulses,
            offset: [0.0; 6],
            homing: false,
            finished: false,
            missed: false,
            unreachable: 0,
        }
        .with_start()
    }

    fn with_start(mut self) -> Demonstrator {
        // Start from where the home pulses put the tip, moving first to a pose above the table.
        let a = self
            .model
            .angles(|ch| self.pulse_for_channel(&self.home, ch));
        let p = crate::servo::kinematics::forward(&a);
        self.now = Pose {
            tip: p.tip,
            roll: 0.0,
            open: 0.0,
        };
        self.queue.push_back(Move::To(
            Pose {
                tip: [200.0, 0.0, 120.0],
                roll: 0.0,
                open: 0.0,
            },
            self.style.speed,
        ));
        self
    }

    /// `pulses[i]` (JOINT_NAMES order) of the joint on channel `ch`.
    fn pulse_for_channel(&self, pulses: &[f32; 6], ch: u8) -> Option<f32> {
        (0..6)
            .find(|i| self.model.channel(*i) == Some(ch))
            .map(|i| pulses[i])
    }

    /// Take the arm back where another driver left it (`pulses`, JOINT_NAMES order): its
    /// pose becomes the arm's, its plan is dropped, and its next tick plans again from
    /// there (a correction from where the other driver was, not a jump back onto the
    /// demonstrator's own path). Where the other driver held the same tip another way
    /// (the wrist's pitch: the demonstrator points the gripper as steeply down as it can),
    /// the commands start at the arm's joints and move onto its own at
    /// [`CATCH_UP_SPEED`], not in one step. Once it is homing, it goes on homing.
    pub fn resume_from(&mut self, pulses: [f32; 6]) {
        if self.homing {
            return;
        }
        let a = self.model.angles(|ch| self.pulse_for_channel(&pulses, ch));
        let p = crate::servo::kinematics::forward(&a);
        self.now = Pose {
            tip: p.tip,
            roll: a.wrist_rotate,
            open: p.opening_mm,
        };
        self.pulses = pulses;
        self.offset = match self.solve(&self.now) {
            Some(own) => std::array::from_fn(|i| pulses[i] - own[i]),
            None => [0.0; 6],
        };
        self.queue.clear();
        self.state.popped(true);
    }

    /// Miss the episode's first grasp (T1's wrap, T5's towel) on purpose, `mm` beyond the
    /// edge of the object (where the magic grasp would take it), in a direction drawn from
    /// the episode's seed: down beside the object, close on nothing — then open, rise just
    /// clear of it, move over it low and grasp it. The miss's ticks are
    /// [`missed_last`](Self::missed_last) (a dataset flags them, so a policy learns the way
    /// back, not the miss). 0: never. Tasks without a grasp are unchanged.
    pub fn miss_first_grasp(&mut self, mm: f32) {
        self.state.miss_first_grasp(mm);
    }

    /// Come in to every grasp low (T1's wrap; the recorder asks only there): at the travel
    /// height to 30 mm beyond the object's edge, down to `mm` above the table, in over the
    /// object at that height, down and close — where a single camera shows the fingers and
    /// the object side by side. 0: from the travel height (as always). A grasp missed on
    /// purpose still comes from the travel height.
    pub fn approach_low(&mut self, mm: f32) {
        self.state.approach_low(mm);
    }

    /// The last tick's command belonged to the grasp missed on purpose
    /// ([`miss_first_grasp`](Self::miss_first_grasp)).
    pub fn missed_last(&self) -> bool {
        self.missed
    }

    /// The task it demonstrates.
    pub fn task(&self) -> Task {
        self.task
    }

    /// Done: the task was finished (or given up) and the arm is home.
    pub fn finished(&self) -> bool {
        self.finished
    }

    /// One control tick of `dt` seconds: the pulses to command (JOINT_NAMES order).
    pub fn tick(&mut self, dt: f32, world: &World, judge: &Judge, setup: &Setup) -> [f32; 6] {
        if self.homing {
            self.missed = false;
            let mut done = true;
            for i in 0..6 {
                let d = self.home[i] - self.pulses[i];
                let step = HOME_SPEED * dt;
                self.pulses[i] += d.clamp(-step, step);
                done &= (self.home[i] - self.pulses[i]).abs() < 0.5;
            }
            self.finished = done;
            return self.pulses;
        }
        if self.queue.is_empty() {
            let moves = plans::plan(self, world, judge, setup);
            if moves.is_empty() {
                self.homing = true;
                self.missed = false;
                return self.pulses;
            }
            self.queue.extend(moves);
        }
        self.missed = self.state.missing();
        self.advance(dt);
        if let Some(p) = self.solve(&self.now) {
            let step = CATCH_UP_SPEED * dt;
            for ((o, out), own) in self.offset.iter_mut().zip(&mut self.pulses).zip(p) {
                *o -= o.clamp(-step, step);
                *out = own + *o;
            }
        } else {
            self.unreachable += 1;
        }
        self.pulses
    }

    /// Follow the front of the queue for `dt`.
    fn advance(&mut self, dt: f32) {
        let Some(m) = self.queue.front_mut() else {
            return;
        };
        match m {
            Move::Wait(t) => {
                *t -= dt;
                if *t <= 0.0 {
                    self.queue.pop_front();
                    self.state.popped(false);
                }
            }
            Move::To(goal, speed) => {
                let (goal, speed) = (*goal, *speed);
                let d = [0, 1, 2].map(|i| goal.tip[i] - self.now.tip[i]);
                let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                let step = speed * dt;
                if len <= step {
                    self.now.tip = goal.tip;
                } else {
                    for (v, di) in self.now.tip.iter_mut().zip(d) {
                        *v += di * step / len;
                    }
                }
                let toward = |v: f32, g: f32, s: f32| v + (g - v).clamp(-s, s);
                self.now.roll = toward(self.now.roll, goal.roll, ROLL_SPEED * dt);
                self.now.open = toward(self.now.open, goal.open, FINGER_SPEED * dt);
                if len <= step && self.now.roll == goal.roll && self.now.open == goal.open {
                    self.queue.pop_front();
                    self.state.popped(false);
                }
            }
        }
    }

    /// Pulses for `p`, the gripper pointing as steeply down as the arm allows.
    fn solve(&self, p: &Pose) -> Option<[f32; 6]> {
        (0..=14).find_map(|k| {
            let t = Target {
                tip: p.tip,
                pitch: -PI / 2.0 + k as f32 * 5f32.to_radians(),
                roll: p.roll,
                opening_mm: p.open,
            };
            self.model.solve(&t).ok()
        })
    }

    /// The roll that turns the fingers' opening direction to `angle` (world, radians)
    /// for a gripper pointing down at the tip `at`, within the wrist's range.
    pub(crate) fn roll_for(&self, at: [f32; 2], angle: f32) -> f32 {
        // Pointing down, the fingers open along π/2 + base − roll.
        let base = at[1].atan2(at[0]);
        let r = super::world::wrap_angle(PI / 2.0 + base - angle);
        // Either direction across the fingers does; take one the wrist reaches (about
        // −1.15..=1.6 rad on the AL5D of board/sim.toml), else the nearer end.
        let alt = super::world::wrap_angle(r + PI);
        let ok = |x: f32| (-1.1..=1.55).contains(&x);
        match (ok(r), ok(alt)) {
            (true, _) => r,
            (false, true) => alt,
            _ => r.clamp(-1.1, 1.55),
        }
    }
}
