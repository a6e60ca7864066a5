//! Building the rapier bodies: the table's walls, the objects, the arm's colliders.

use super::{FLAT_MM, Kind, Spec, Thing, m};
use rapier2d::prelude::*;

/// Collision group of the arm's parts.
pub(super) const ARM: Group = Group::GROUP_1;
/// Collision group of the table's walls.
const WALL: Group = Group::GROUP_2;
/// Length of a plier's handle from the hinge, mm.
pub const HANDLE_MM: f32 = 115.0;
/// Length of a plier's jaw from the hinge, mm.
pub const JAW_MM: f32 = 42.0;
/// Radius of a plier's handle, mm.
pub const HANDLE_RADIUS_MM: f32 = 5.0;

/// Object `i`'s collision group (one bit each, after the arm's and the walls').
fn group(i: usize) -> Group {
    Group::from_bits_truncate(1u32 << (2 + i.min(29)))
}

/// What an object collides with besides the arm and the walls: every other object, unless
/// it is flat (then nothing else: see the module docs).
fn objects_mask(kind: &Kind) -> Group {
    if kind.height() <= FLAT_MM {
        Group::empty()
    } else {
        Group::from_bits_truncate(!0u32 << 2)
    }
}

/// Mass of each object, kg (plausible for the paper's objects).
fn mass(kind: &Kind) -> f32 {
    match kind {
        Kind::Wrap { .. } => 0.01,
        Kind::Plate { .. } => 0.15,
        Kind::Block { .. } => 0.3,
        Kind::Towel { .. } => 0.05,
        Kind::Pliers => 0.08,
    }
}

/// The four edges of the table, as fixed walls 5 cm thick just outside it.
pub(super) fn walls(phys: &mut PhysicsWorld, table: [f32; 4]) {
    let [x0, y0, x1, y1] = table.map(m);
    let t = 0.05;
    let (cx, cy, hx, hy) = (
        (x0 + x1) / 2.0,
        (y0 + y1) / 2.0,
        (x1 - x0) / 2.0,
        (y1 - y0) / 2.0,
    );
    let body = phys.insert_body(RigidBodyBuilder::fixed());
    let groups = InteractionGroups::new(WALL, Group::ALL & !ARM, InteractionTestMode::And);
    for (x, y, w, h) in [
        (cx, y0 - t, hx + 2.0 * t, t),
        (cx, y1 + t, hx + 2.0 * t, t),
        (x0 - t, cy, t, hy + 2.0 * t),
        (x1 + t, cy, t, hy + 2.0 * t),
    ] {
        let c = ColliderBuilder::cuboid(w, h)
            .translation(Vector::new(x, y))
            .collision_groups(groups);
        insert_collider(phys, c, body);
    }
}

fn insert_collider(
    phys: &mut PhysicsWorld,
    c: impl Into<Collider>,
    body: RigidBodyHandle,
) -> ColliderHandle {
    let PhysicsWorld {
        colliders, bodies, ..
    } = phys;
    colliders.insert_with_parent(c, body, bodies)
}

fn dynamic(at: Vector, yaw: f32) -> RigidBodyBuilder {
    RigidBodyBuilder::dynamic()
        .pose(Pose::new(at, yaw))
        .linear_damping(super::DAMPING)
        .angular_damping(super::DAMPING)
        .ccd_enabled(true)
        // A sleeping body is not woken by a kinematic finger pressing into it once its
        // contact filter changes; a handful of bodies costs nothing to keep awake.
        .can_sleep(false)
}

/// Object `i` of `s`: its body (and for pliers the second half and the hinge).
pub(super) fn thing(phys: &mut PhysicsWorld, i: usize, s: &Spec) -> Thing {
    let g = group(i);
    let filter = ARM | WALL | objects_mask(&s.kind);
    let groups = InteractionGroups::new(g, filter, InteractionTestMode::And);
    let at = Vector::new(m(s.at[0]), m(s.at[1]));
    let with = |c: ColliderBuilder, area: f32| {
        c.collision_groups(groups)
            .density(mass(&s.kind) / area.max(1e-6))
            .friction(0.6)
    };
    if s.kind == Kind::Pliers {
        let (a, b) = (
            phys.insert_body(dynamic(at, s.yaw - s.open / 2.0)),
            phys.insert_body(dynamic(at, s.yaw + s.open / 2.0)),
        );
        // Each half is a straight lever through the hinge: its handle (towards −x) on one
        // side, its jaw (towards +x) on the other, so the halves cross at the hinge. Half A
        // (handle on the left, +y) is turned by −open/2, half B by +open/2.
        for (body, side) in [(a, 1.0f32), (b, -1.0)] {
            let r = m(HANDLE_RADIUS_MM);
            let handle = ColliderBuilder::capsule_from_endpoints(
                Vector::new(-m(HANDLE_MM), side * r),
                Vector::new(0.0, side * r),
                r,
            );
            let jaw = ColliderBuilder::capsule_from_endpoints(
                Vector::new(0.0, -side * m(1.5)),
                Vector::new(m(JAW_MM), -side * m(1.5)),
                m(2.5),
            );
            let area = 2.0 * r * m(HANDLE_MM);
            insert_collider(phys, with(handle, area), body);
            insert_collider(phys, with(jaw, area), body);
        }
        // The hinge: the halves turn about the pivot; the angle B − A stays in
        // [0, 0.8] rad (closed at 0), with a little friction.
        let joint = RevoluteJointBuilder::new()
            .local_anchor1(Vector::ZERO)
            .local_anchor2(Vector::ZERO)
            .limits([0.0, 0.8])
            .motor_velocity(0.0, 0.002)
            .contacts_enabled(false);
        phys.impulse_joints.insert(a, b, joint, true);
        return Thing {
            kind: s.kind,
            body: a,
            other: Some(b),
            group: g,
        };
    }
    let (shape, area) = match s.kind {
        Kind::Wrap { half } => (
            ColliderBuilder::cuboid(m(half), m(half)),
            4.0 * m(half) * m(half),
        ),
        Kind::Towel { half } => (
            ColliderBuilder::cuboid(m(half[0]), m(half[1])),
            4.0 * m(half[0]) * m(half[1]),
        ),
        Kind::Block { half, .. } => (
            ColliderBuilder::cuboid(m(half[0]), m(half[1])),
            4.0 * m(half[0]) * m(half[1]),
        ),
        Kind::Plate { radius } => (
            ColliderBuilder::ball(m(radius)),
            std::f32::consts::PI * m(radius) * m(radius),
        ),
        Kind::Pliers => unreachable!("pliers are built above"),
    };
    let body = phys.insert_body(dynamic(at, s.yaw));
    insert_collider(phys, with(shape, area), body);
    Thing {
        kind: s.kind,
        body,
        other: None,
        group: g,
    }
}

/// The arm's four kinematic colliders: two fingertip discs, the gripper, the forearm.
pub(super) fn arm_parts(phys: &mut PhysicsWorld) -> [(RigidBodyHandle, ColliderHandle); 4] {
    let r = m(crate::servo::kinematics::FINGER_HALF_MM);
    [0, 1, 2, 3].map(|k| {
        let body = phys.insert_body(RigidBodyBuilder::kinematic_position_based());
        let shape = if k < 2 {
            ColliderBuilder::ball(r)
        } else {
            ColliderBuilder::capsule_x(0.01, r)
        };
        let c = shape.friction(0.8).collision_groups(InteractionGroups::new(
            ARM,
            Group::empty(),
            InteractionTestMode::And,
        ));
        let collider = insert_collider(phys, c, body);
        (body, collider)
    })
}

/// Take (`held`) or let go of `t`: kinematic and without contacts while held.
pub(super) fn set_held(phys: &mut PhysicsWorld, t: &Thing, held: bool) {
    if let Some(rb) = phys.bodies.get_mut(t.body) {
        let kind = if held {
            RigidBodyType::KinematicPositionBased
        } else {
            RigidBodyType::Dynamic
        };
        rb.set_body_type(kind, true);
        rb.set_linvel(Vector::ZERO, true);
        rb.set_angvel(0.0, true);
        let colliders: Vec<ColliderHandle> = rb.colliders().to_vec();
        for c in colliders {
            if let Some(c) = phys.colliders.get_mut(c) {
                c.set_enabled(!held);
            }
        }
    }
}
