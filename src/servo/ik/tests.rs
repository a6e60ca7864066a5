use super::*;
use crate::servo::kinematics::{norm, sub};
use crate::servo::{ArmConfig, JointConfig};
use std::f32::consts::FRAC_PI_2;

/// The simulated board's arm (board/sim.toml's limits).
fn arm() -> ArmConfig {
    let j = |name: &str, channel, min_us, centre_us, max_us| JointConfig {
        name: name.into(),
        channel,
        min_us,
        centre_us,
        max_us,
        home_us: centre_us,
    };
    ArmConfig {
        max_speed_us_per_s: 480,
        home_speed_us_per_s: 300,
        release_on_shutdown: false,
        joints: vec![
            j("base", 0, 600, 1500, 2400),
            j("shoulder", 1, 600, 1500, 2200),
            j("elbow", 2, 600, 1250, 2200),
            j("wrist", 3, 600, 1500, 2400),
            j("wrist_rotate", 4, 600, 1350, 2400),
            j("gripper", 5, 600, 1500, 2400),
        ],
    }
}

/// Where `pulses` put the gripper, as a target.
fn target_of(m: &ArmModel, pulses: &[f32; 6]) -> Target {
    target_at(&m.angles(|ch| pulses.get(usize::from(ch)).copied()))
}

/// A small seeded generator (no dependency for a test).
fn lcg(state: &mut u64) -> f32 {
    *state = state
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*state >> 40) as f32) / (1u64 << 24) as f32
}

#[test]
fn round_trip_within_half_a_millimetre_over_the_workspace() {
    let cfg = arm();
    let m = ArmModel::new(&cfg);
    let mut s = 7u64;
    let (mut worst, mut checked) = (0.0f32, 0);
    for _ in 0..5000 {
        let mut p = [0.0f32; 6];
        for (i, j) in cfg.joints.iter().enumerate() {
            let (lo, hi) = (f32::from(j.min_us), f32::from(j.max_us));
            p[i] = lo + (hi - lo) * lcg(&mut s);
        }
        let t = target_of(&m, &p);
        // The workspace is in front of the base: a pose leaning back over it (the tip
        // behind the base axis in the arm's plane) is the other branch, reached by
        // turning the base half a turn, which the limits do not allow.
        let a = m.angles(|ch| p.get(usize::from(ch)).copied());
        if t.tip[0] * a.base.cos() + t.tip[1] * a.base.sin() < 1.0 {
            continue;
        }
        checked += 1;
        let q = m
            .solve(&t)
            .unwrap_or_else(|e| panic!("{p:?} is inside the limits: {e}"));
        let back = target_of(&m, &q);
        let err = norm(sub(back.tip, t.tip));
        worst = worst.max(err);
        assert!(err < 0.5, "{p:?} → {q:?}: {err} mm");
        assert!((back.pitch - t.pitch).abs() < 1e-3, "pitch {p:?}");
        assert!((back.opening_mm - t.opening_mm).abs() < 1e-3);
    }
    assert!(checked > 3000, "only {checked} poses in front of the base");
    assert!(worst < 0.5);
}

#[test]
fn a_grasp_pose_on_the_table_is_reachable_pointing_down() {
    let m = ArmModel::new(&arm());
    for r in [150.0f32, 200.0, 250.0, 290.0] {
        for yaw in [-1.0f32, 0.0, 1.0] {
            let t = Target {
                tip: [r * yaw.cos(), r * yaw.sin(), 15.0],
                pitch: -FRAC_PI_2,
                roll: 0.0,
                opening_mm: 30.0,
            };
            let p = m
                .solve(&t)
                .unwrap_or_else(|e| panic!("r {r} yaw {yaw}: {e}"));
            let back = target_of(&m, &p);
            assert!(norm(sub(back.tip, t.tip)) < 0.5);
        }
    }
}

#[test]
fn unreachable_and_out_of_limit_targets_are_named() {
    let m = ArmModel::new(&arm());
    let far = Target {
        tip: [900.0, 0.0, 50.0],
        pitch: 0.0,
        roll: 0.0,
        opening_mm: 0.0,
    };
    let e = m.solve(&far).unwrap_err();
    assert!(matches!(e, IkError::Unreachable { .. }), "{e}");
    assert!(e.to_string().contains("out of reach"), "{e}");
    // Behind the base: the base would have to turn 180°.
    let behind = Target {
        tip: [-200.0, 0.0, 100.0],
        ..far
    };
    let e = m.solve(&behind).unwrap_err();
    assert!(
        matches!(e, IkError::OutsideLimits { joint: "base", .. }),
        "{e}"
    );
    assert!(e.to_string().contains("arm.joints"), "{e}");
    let nan = Target {
        tip: [f32::NAN, 0.0, 0.0],
        ..far
    };
    assert!(matches!(m.solve(&nan), Err(IkError::NotFinite(_))));
    // A joint missing from the config is named.
    let mut few = arm();
    few.joints.retain(|j| j.name != "wrist");
    let t = Target {
        tip: [250.0, 0.0, 15.0],
        pitch: -FRAC_PI_2,
        roll: 0.0,
        opening_mm: 10.0,
    };
    assert_eq!(
        ArmModel::new(&few).solve(&t),
        Err(IkError::MissingJoint("wrist"))
    );
}
