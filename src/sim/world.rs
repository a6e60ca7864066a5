//! The objects on the table as planar rigid bodies (rapier2d), moved by the arm.
//!
//! # Model
//! The table is a plane seen from above: each object is a 2-D rigid body (position and
//! yaw) with its height as a property. There is no gravity in the plane; the table's
//! friction is linear and angular damping ([`DAMPING`]), tuned so that an object pushed at
//! 0.2 m/s slides about 2.5 cm once let go. The table's edges are fixed walls. Units
//! inside rapier are metres (its tolerances are made for them); everything outside this
//! module is in millimetres.
//!
//! # The arm
//! Four parts of the arm are kinematic colliders, moved every physics step to where the
//! forward kinematics of the emulator's interpolated pulses puts them: the two fingertips
//! (discs of the finger's radius), the gripper body (a capsule from the wrist to the palm,
//! where the fingers start: between the fingers is empty) and the forearm (elbow to wrist). A part touches an object only while its
//! lowest point is below the object's top, so an arm passing over an object leaves it
//! alone and a gripper lowered beside it pushes it. The soft things (bubble wrap, towel)
//! are squashed by the fingers rather than pushed: no part of the arm collides with them
//! (the gripper takes them by the grasp rule below). Flat things (10 mm or less: the wrap
//! and the towel) collide with the walls only: other objects slide over and under them,
//! and a wrap dropped onto a plate stays in it.
//!
//! # Grasping (a "magic" rule, as simulators of cheap grippers do)
//! A graspable object (bubble wrap, towel) is taken when the fingers close below
//! [`GRASP_MM`] with the point between the fingertips over the object and lower than
//! [`GRASP_REACH_MM`] above its top: it becomes kinematic and follows the gripper in the
//! plane (turning with it), drawn lifted to the fingertips' height. Opening the fingers
//! past [`RELEASE_MM`] lets go: the object is dynamic again where it is and rests on the
//! table (flat things do not collide with the plate, so one dropped over a plate lies in
//! it). One object is held at a time.
//!
//! # Time
//! [`World::step`] advances one fixed step of [`PHYSICS_HZ`]; the episode driver steps it
//! on the stepped clock, independent of the control rate. Dynamic bodies use continuous
//! collision detection, and at the arm's top speed (the safety stage's
//! `max_speed_us_per_s`, 3600 µs/s on the simulated board) a fingertip moves less than its
//! radius per step, so nothing tunnels. The same inputs give the same trajectory bit for
//! bit (rapier is deterministic on one machine; no parallel solver).

pub mod build;

use crate::servo::kinematics::{ArmPoints, FINGER_HALF_MM};
use rapier2d::prelude::*;

/// Physics steps per simulated second.
pub const PHYSICS_HZ: u32 = 200;
/// Linear and angular damping of every object on the table (1/s).
pub const DAMPING: f32 = 8.0;
/// Fingers closing below this opening take a graspable object between them, mm.
pub const GRASP_MM: f32 = 12.0;
/// The fingertips may be at most this far above a graspable object's top to take it, mm.
pub const GRASP_REACH_MM: f32 = 12.0;
/// Fingers opening past this let go of what they hold, mm.
pub const RELEASE_MM: f32 = 16.0;
/// Objects this low or lower are flat: only the arm and the walls touch them, mm.
pub const FLAT_MM: f32 = 10.0;

/// What an object is, and its size (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Kind {
    /// Bubble wrap: a flat square pad of side `2·half`, graspable.
    Wrap {
        /// Half the side, mm.
        half: f32,
    },
    /// A round plate of radius `radius` with a low rim.
    Plate {
        /// Radius, mm.
        radius: f32,
    },
    /// A rectangular box.
    Block {
        /// Half length and half width, mm.
        half: [f32; 2],
        /// Height, mm.
        height: f32,
    },
    /// A towel: flat, graspable.
    Towel {
        /// Half length and half width, mm.
        half: [f32; 2],
    },
    /// Pliers lying flat: two halves on a hinge at the pose's origin, jaws towards the
    /// pose's `+x`, handles towards `−x` ([`build::HANDLE_MM`] long).
    Pliers,
}

impl Kind {
    /// Its name, as datasets write it: `wrap`, `plate`, `block`, `towel`, `pliers`.
    pub fn name(&self) -> &'static str {
        match self {
            Kind::Wrap { .. } => "wrap",
            Kind::Plate { .. } => "plate",
            Kind::Block { .. } => "block",
            Kind::Towel { .. } => "towel",
            Kind::Pliers => "pliers",
        }
    }
    /// The object's height above the table, mm.
    pub fn height(&self) -> f32 {
        match *self {
            Kind::Wrap { .. } => 8.0,
            Kind::Plate { .. } => 18.0,
            Kind::Block { height, .. } => height,
            Kind::Towel { .. } => 5.0,
            Kind::Pliers => 12.0,
        }
    }
    /// Whether the magic grasp takes it.
    pub fn graspable(&self) -> bool {
        self.grasp_half().is_some()
    }
    /// Half length and half width of what the magic grasp takes (the fingertips' point
    /// inside it, in the object's frame), mm; `None` for what it does not take.
    pub fn grasp_half(&self) -> Option<[f32; 2]> {
        match *self {
            Kind::Wrap { half } => Some([half, half]),
            Kind::Towel { half } => Some(half),
            _ => None,
        }
    }
}

/// One object to put on the table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spec {
    /// What it is.
    pub kind: Kind,
    /// Where, mm on the table.
    pub at: [f32; 2],
    /// Rotation about the vertical, radians.
    pub yaw: f32,
    /// Pliers only: the angle between the two halves, radians (0: closed).
    pub open: f32,
}

/// An object's state, for the tasks' tests and the renderer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// What it is.
    pub kind: Kind,
    /// Position on the table, mm.
    pub at: [f32; 2],
    /// Rotation about the vertical, radians.
    pub yaw: f32,
    /// Pliers only: the angle between the halves, radians.
    pub open: f32,
    /// Height of its underside above the table, mm (> 0 while held).
    pub lift: f32,
    /// Held by the gripper.
    pub held: bool,
}

struct Thing {
    kind: Kind,
    body: RigidBodyHandle,
    /// Pliers: the second half.
    other: Option<RigidBodyHandle>,
    group: Group,
}

struct Held {
    thing: usize,
    /// Object position relative to the tip, in the gripper's frame (m), and yaw offset.
    offset: Vector,
    yaw: f32,
    lift: f32,
}

/// The table with its objects and the arm's colliders (see the module docs).
pub struct World {
    phys: PhysicsWorld,
    things: Vec<Thing>,
    /// Fingertip 0, fingertip 1, gripper body, forearm.
    parts: [(RigidBodyHandle, ColliderHandle); 4],
    held: Option<Held>,
    opening: f32,
    /// The fingers closed through [`GRASP_MM`] in the last step (a grasp tried).
    closed: bool,
    steps: u64,
}

/// mm → m.
pub(crate) fn m(mm: f32) -> f32 {
    mm / 1000.0
}

impl World {
    /// The table `[x0, y0, x1, y1]` (mm) with `objects` on it and the arm at `arm`.
    pub fn new(table: [f32; 4], objects: &[Spec], arm: &ArmPoints) -> World {
        let mut phys = PhysicsWorld::new();
        phys.gravity = Vector::ZERO;
        phys.integration_parameters.dt = 1.0 / PHYSICS_HZ as f32;
        build::walls(&mut phys, table);
        let things = objects
            .iter()
            .enumerate()
            .map(|(i, s)| build::thing(&mut phys, i, s))
            .collect();
        let parts = build::arm_parts(&mut phys);
        let mut w = World {
            phys,
            things,
            parts,
            held: None,
            opening: arm.opening_mm,
            closed: false,
            steps: 0,
        };
        w.place_arm(arm, true);
        w
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// One physics step with the arm at `arm` (where it is at the end of the step).
    pub fn step(&mut self, arm: &ArmPoints) {
        self.place_arm(arm, false);
        self.grasp(arm);
        self.phys.step();
        self.steps += 1;
    }

    /// Move the arm's colliders to `arm`, and let each touch the objects it is low enough for.
    fn place_arm(&mut self, arm: &ArmPoints, teleport: bool) {
        let r = FINGER_HALF_MM;
        let segs = [
            (arm.finger_tips[0], arm.finger_tips[0]),
            (arm.finger_tips[1], arm.finger_tips[1]),
            (arm.wrist, arm.palm),
            (arm.elbow, arm.wrist),
        ];
        for (k, (a, b)) in segs.iter().enumerate() {
            let (body, collider) = self.parts[k];
            let mid = Vector::new(m(a[0] + b[0]) / 2.0, m(a[1] + b[1]) / 2.0);
            let d = Vector::new(m(b[0] - a[0]), m(b[1] - a[1]));
            let pose = Pose::new(mid, d.y.atan2(d.x));
            if let Some(rb) = self.phys.bodies.get_mut(body) {
                if teleport {
                    rb.set_position(pose, true);
                } else {
                    rb.set_next_kinematic_position(pose);
                }
            }
            // Lowest point of the part (the fingertips' discs reach their radius lower).
            let low = a[2].min(b[2]) - if k < 2 { r } else { 0.0 };
            let mut filter = Group::empty();
            for t in &self.things {
                if low < t.kind.height() && !t.kind.graspable() {
                    filter |= t.group;
                }
            }
            if let Some(c) = self.phys.colliders.get_mut(collider) {
                if k >= 2 {
                    c.set_shape(SharedShape::capsule_x(d.length() / 2.0, m(r)));
                }
                c.set_collision_groups(InteractionGroups::new(
                    build::ARM,
                    filter,
                    InteractionTestMode::And,
                ));
            }
        }
    }

    /// The magic grasp and release (see the module docs).
    fn grasp(&mut self, arm: &ArmPoints) {
        let was = self.opening;
        self.opening = arm.opening_mm;
        self.closed = was >= GRASP_MM && arm.opening_mm < GRASP_MM;
        let gripper_yaw = arm.open_axis[1].atan2(arm.open_axis[0]);
        let tip = Vector::new(m(arm.tip[0]), m(arm.tip[1]));
        if let Some(h) = &mut self.held {
            let t = &self.things[h.thing];
            if arm.opening_mm > RELEASE_MM {
                build::set_held(&mut self.phys, t, false);
                self.held = None;
                return;
            }
            h.lift = (arm.tip[2] - t.kind.height() / 2.0).max(0.0);
            let pose = Pose::new(
                tip + Rot2::new(gripper_yaw).transform_vector(h.offset),
                gripper_yaw + h.yaw,
            );
            if let Some(rb) = self.phys.bodies.get_mut(t.body) {
                rb.set_next_kinematic_position(pose);
            }
            return;
        }
        if !self.closed {
            return;
        }
        for (i, t) in self.things.iter().enumerate() {
            if !t.kind.graspable() || arm.tip[2] > t.kind.height() + GRASP_REACH_MM {
                continue;
            }
            let Some(rb) = self.phys.bodies.get(t.body) else {
                continue;
            };
            let local = rb.position().inverse_transform_point(tip);
            let Some(half) = t.kind.grasp_half() else {
                continue;
            };
            if local.x.abs() <= m(half[0]) && local.y.abs() <= m(half[1]) {
                let pose = *rb.position();
                let g = Rot2::new(gripper_yaw);
                self.held = Some(Held {
                    thing: i,
                    offset: g.inverse_transform_vector(pose.translation - tip),
                    yaw: pose.rotation.angle() - gripper_yaw,
                    lift: 0.0,
                });
                build::set_held(&mut self.phys, t, true);
                return;
            }
        }
    }

    /// Number of objects.
    pub fn len(&self) -> usize {
        self.things.len()
    }

    /// Whether there are no objects.
    pub fn is_empty(&self) -> bool {
        self.things.is_empty()
    }

    /// Whether the fingers closed through [`GRASP_MM`] in the last step: the moment the
    /// grasp rule tries to take what is between them.
    pub fn fingers_closed(&self) -> bool {
        self.closed
    }

    /// The object held now, if any.
    pub fn held(&self) -> Option<usize> {
        self.held.as_ref().map(|h| h.thing)
    }

    /// The state of object `i` (panics on an index past [`World::len`]: a bug).
    pub fn state(&self, i: usize) -> State {
        let t = &self.things[i];
        let pose = self.phys.bodies[t.body].position();
        let open = t.other.map_or(0.0, |o| {
            let a = self.phys.bodies[o].position().rotation.angle();
            wrap_angle(pose.rotation.angle() - a).abs()
        });
        let held = self.held.as_ref().filter(|h| h.thing == i);
        State {
            kind: t.kind,
            at: [pose.translation.x * 1000.0, pose.translation.y * 1000.0],
            yaw: match t.other {
                // The pliers' axis halves the angle between the halves.
                Some(o) => {
                    let b = self.phys.bodies[o].position().rotation.angle();
                    b + wrap_angle(pose.rotation.angle() - b) / 2.0
                }
                None => pose.rotation.angle(),
            },
            open,
            lift: held.map_or(0.0, |h| h.lift),
            held: held.is_some(),
        }
    }
}

/// `a` in (−π, π].
pub fn wrap_angle(a: f32) -> f32 {
    let t = std::f32::consts::TAU;
    let r = a.rem_euclid(t);
    if r > t / 2.0 { r - t } else { r }
}

#[cfg(test)]
pub(crate) mod tests;
