use super::*;
use crate::servo::ik::{Target, inverse};
use crate::servo::kinematics::forward;
use std::f32::consts::FRAC_PI_2;

const TABLE: [f32; 4] = [-160.0, -380.0, 560.0, 380.0];

/// The arm with its tip at `tip`, pointing down, fingers `open` mm apart (also used by
/// the task tests).
pub(crate) fn arm_at(tip: [f32; 3], open: f32) -> ArmPoints {
    forward(
        &inverse(&Target {
            tip,
            pitch: -FRAC_PI_2,
            roll: 0.0,
            opening_mm: open,
        })
        .unwrap(),
    )
}

fn block(at: [f32; 2]) -> Spec {
    Spec {
        kind: Kind::Block {
            half: [50.0, 35.0],
            height: 60.0,
        },
        at,
        yaw: 0.0,
        open: 0.0,
    }
}

/// Move the tip in a straight line from `a` to `b` over `steps` physics steps.
fn sweep(w: &mut World, a: [f32; 3], b: [f32; 3], open: f32, steps: u32) {
    for k in 1..=steps {
        let f = k as f32 / steps as f32;
        let p = [0, 1, 2].map(|i| a[i] + (b[i] - a[i]) * f);
        w.step(&arm_at(p, open));
    }
}

fn settle(w: &mut World, at: [f32; 3], open: f32) {
    for _ in 0..PHYSICS_HZ {
        w.step(&arm_at(at, open));
    }
}

#[test]
fn a_low_push_moves_the_object_in_the_pushed_direction_a_high_pass_does_not() {
    let high = [150.0, 0.0, 150.0];
    let mut w = World::new(TABLE, &[block([250.0, 0.0])], &arm_at(high, 0.0));
    // Over the top (fingertips at 100 mm, the block is 60 mm high): nothing moves.
    sweep(&mut w, [150.0, 0.0, 100.0], [300.0, 0.0, 100.0], 0.0, 200);
    let s = w.state(0);
    assert!(
        (s.at[0] - 250.0).abs() < 0.01 && s.at[1].abs() < 0.01,
        "{s:?}"
    );
    // Low, from the near side outwards: the block slides forward, not sideways.
    sweep(&mut w, [300.0, 0.0, 100.0], [170.0, 0.0, 100.0], 0.0, 100);
    sweep(&mut w, [170.0, 0.0, 100.0], [170.0, 0.0, 20.0], 0.0, 100);
    sweep(&mut w, [170.0, 0.0, 20.0], [230.0, 0.0, 20.0], 0.0, 200);
    settle(&mut w, [230.0, 0.0, 20.0], 0.0);
    let s = w.state(0);
    assert!(s.at[0] > 270.0, "pushed forward: {s:?}");
    assert!(s.at[1].abs() < 5.0 && s.yaw.abs() < 0.1, "{s:?}");
    // Friction stops it: it has come to rest (well under a millimetre in the next second).
    let before = w.state(0).at;
    settle(&mut w, [230.0, 0.0, 20.0], 0.0);
    let after = w.state(0).at;
    assert!(
        (after[0] - before[0]).hypot(after[1] - before[1]) < 0.5,
        "{before:?} {after:?}"
    );
}

#[test]
fn grasp_lift_carry_release() {
    let wrap = Spec {
        kind: Kind::Wrap { half: 20.0 },
        at: [250.0, 50.0],
        yaw: 0.3,
        open: 0.0,
    };
    let mut w = World::new(TABLE, &[wrap], &arm_at([250.0, 50.0, 120.0], 30.0));
    // Down over it, open; then close: taken.
    sweep(&mut w, [250.0, 50.0, 120.0], [250.0, 50.0, 12.0], 30.0, 100);
    assert_eq!(w.held(), None);
    for k in 0..40 {
        let open = 30.0 - k as f32 * 0.75;
        w.step(&arm_at([250.0, 50.0, 12.0], open));
    }
    assert_eq!(w.held(), Some(0));
    // Lift and carry: it follows the tip, drawn lifted.
    sweep(&mut w, [250.0, 50.0, 12.0], [200.0, -80.0, 90.0], 0.0, 300);
    let s = w.state(0);
    assert!(s.held && s.lift > 70.0, "{s:?}");
    // Between the fingers, where they took it.
    assert!((s.at[0] - 200.0).hypot(s.at[1] + 80.0) < 8.0, "{s:?}");
    let carried = s.at;
    // Open: let go where it is; it rests on the table.
    settle(&mut w, [200.0, -80.0, 90.0], 30.0);
    let s = w.state(0);
    assert!(!s.held && s.lift == 0.0 && w.held().is_none(), "{s:?}");
    assert!(
        (s.at[0] - carried[0]).hypot(s.at[1] - carried[1]) < 2.0,
        "{s:?}"
    );
}

#[test]
fn closing_beside_an_object_does_not_take_it() {
    let wrap = Spec {
        kind: Kind::Wrap { half: 20.0 },
        at: [250.0, 50.0],
        yaw: 0.0,
        open: 0.0,
    };
    let mut w = World::new(TABLE, &[wrap], &arm_at([250.0, 150.0, 12.0], 30.0));
    for k in 0..40 {
        w.step(&arm_at([250.0, 150.0, 12.0], 30.0 - k as f32 * 0.75));
    }
    assert_eq!(w.held(), None);
}

#[test]
fn nothing_tunnels_at_the_arms_top_speed() {
    // board/sim.toml's top speed, 3600 µs/s: the base sweeps 5.7 rad/s, the tip ~1.7 m/s
    // at 300 mm; here 2 m/s (10 mm per step) straight through a plate.
    let plate = Spec {
        kind: Kind::Plate { radius: 60.0 },
        at: [250.0, 0.0],
        yaw: 0.0,
        open: 0.0,
    };
    let mut w = World::new(TABLE, &[plate], &arm_at([250.0, -150.0, 10.0], 0.0));
    sweep(&mut w, [250.0, -150.0, 10.0], [250.0, 150.0, 10.0], 0.0, 30);
    let s = w.state(0);
    assert!(
        s.at[1] > 60.0,
        "the plate was pushed ahead, not passed through: {s:?}"
    );
}

#[test]
fn the_same_inputs_give_the_same_trajectory_bit_for_bit() {
    let run = || {
        let objs = [
            block([280.0, 0.0]),
            Spec {
                kind: Kind::Pliers,
                at: [200.0, -150.0],
                yaw: 2.0,
                open: 0.4,
            },
        ];
        let mut w = World::new(TABLE, &objs, &arm_at([150.0, 0.0, 150.0], 0.0));
        sweep(&mut w, [150.0, 0.0, 150.0], [200.0, 10.0, 20.0], 0.0, 60);
        sweep(&mut w, [200.0, 10.0, 20.0], [290.0, -40.0, 20.0], 0.0, 200);
        sweep(
            &mut w,
            [300.0, -40.0, 20.0],
            [200.0, -160.0, 8.0],
            10.0,
            200,
        );
        (w.state(0), w.state(1), w.steps())
    };
    assert_eq!(run(), run());
}

#[test]
fn pliers_close_when_their_handles_are_squeezed() {
    let p = Spec {
        kind: Kind::Pliers,
        at: [260.0, 0.0],
        yaw: 0.0,
        open: 0.45,
    };
    // Fingers around the handles 50 mm behind the hinge, open across them.
    let grip = [210.0, 0.0, 8.0];
    let mut w = World::new(TABLE, &[p], &arm_at([210.0, 0.0, 100.0], 32.0));
    assert!((w.state(0).open - 0.45).abs() < 1e-3);
    sweep(&mut w, [210.0, 0.0, 100.0], grip, 32.0, 100);
    // Closed handles are 20 mm across: squeeze a little past that.
    for k in 0..200 {
        w.step(&arm_at(grip, 32.0 - k as f32 * 0.075));
    }
    settle(&mut w, grip, 17.0);
    let s = w.state(0);
    // Contacts are slightly soft: shut to within a few degrees.
    assert!(s.open < 0.06, "squeezed shut: {s:?}");
}
