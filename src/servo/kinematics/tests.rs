//! Forward kinematics of the AL5D checked against known poses and the documented directions.

use super::*;
use crate::servo::JointConfig;

fn arm() -> ArmConfig {
    let j = |name: &str, channel, centre_us| JointConfig {
        name: name.into(),
        channel,
        min_us: 600,
        centre_us,
        max_us: 2400,
        home_us: centre_us,
    };
    ArmConfig {
        max_speed_us_per_s: 480,
        home_speed_us_per_s: 300,
        release_on_shutdown: false,
        joints: vec![
            j("base", 0, 1500),
            j("shoulder", 1, 1500),
            j("elbow", 2, 1250),
            j("wrist", 3, 1500),
            j("wrist_rotate", 4, 1350),
            j("gripper", 5, 1600),
        ],
    }
}

fn pose(pulses: [f32; 6]) -> ArmPoints {
    forward(&ArmModel::new(&arm()).angles(|ch| pulses.get(usize::from(ch)).copied()))
}

const CENTRE: [f32; 6] = [1500.0, 1500.0, 1250.0, 1500.0, 1350.0, 1600.0];

fn close(a: Vec3, b: Vec3) -> bool {
    norm(sub(a, b)) < 1e-3
}

#[test]
fn centre_pose_is_an_upright_gamma() {
    let p = pose(CENTRE);
    assert!(close(p.shoulder, [0.0, 0.0, 67.0]));
    assert!(
        close(p.elbow, [0.0, 0.0, 213.0]),
        "humerus vertical: {:?}",
        p.elbow
    );
    assert!(
        close(p.wrist, [187.0, 0.0, 213.0]),
        "forearm level, forward: {:?}",
        p.wrist
    );
    assert!(close(p.tip, [273.0, 0.0, 213.0]), "{:?}", p.tip);
    // Plausible for a desk arm: reach under 45 cm, height under 30 cm, above the table.
    let reach = p.tip[0].hypot(p.tip[1]);
    assert!((200.0..450.0).contains(&reach) && (100.0..300.0).contains(&p.tip[2]));
}

#[test]
fn silent_channels_and_missing_joints_sit_at_centre() {
    let m = ArmModel::new(&arm());
    assert_eq!(
        m.angles(|_| None),
        ArmModel::new(&arm()).angles(|ch| CENTRE.get(usize::from(ch)).copied())
    );
    let mut few = arm();
    few.joints.retain(|j| j.name != "wrist_rotate");
    let a = ArmModel::new(&few).angles(|_| Some(2000.0));
    assert_eq!(a.wrist_rotate, 0.0);
    assert_eq!(ArmModel::new(&few).channel(4), None);
    assert_eq!(ArmModel::new(&few).channel(5), Some(5));
}

#[test]
fn base_rotation_turns_the_wrist_about_z() {
    let c = pose(CENTRE);
    for (us, deg) in [(2500.0, 90.0f32), (1000.0, -45.0), (1833.3334, 30.0)] {
        let mut q = CENTRE;
        q[0] = us;
        let p = pose(q);
        let (s, co) = deg.to_radians().sin_cos();
        let want = [
            c.wrist[0] * co - c.wrist[1] * s,
            c.wrist[0] * s + c.wrist[1] * co,
            c.wrist[2],
        ];
        assert!(close(p.wrist, want), "{us} µs: {:?} vs {:?}", p.wrist, want);
        assert!((norm(p.wrist) - norm(c.wrist)).abs() < 1e-3);
    }
}

#[test]
fn shoulder_and_elbow_move_the_wrist_the_documented_way() {
    let c = pose(CENTRE);
    let mut q = CENTRE;
    q[1] = 1800.0; // shoulder forward
    let p = pose(q);
    assert!(p.elbow[0] > c.elbow[0] && p.elbow[2] < c.elbow[2]);
    assert!((norm(sub(p.elbow, p.shoulder)) - HUMERUS_MM).abs() < 1e-3);
    let mut q = CENTRE;
    q[2] = 1600.0; // elbow straightens: forearm rises
    assert!(pose(q).wrist[2] > c.wrist[2]);
    let mut q = CENTRE;
    q[3] = 1000.0; // wrist down
    let p = pose(q);
    assert!(p.tip[2] < c.tip[2] && close(p.wrist, c.wrist));
    assert!((norm(sub(p.tip, p.wrist)) - GRIPPER_MM).abs() < 1e-3);
}

#[test]
fn gripper_opening_is_monotone_and_clamped() {
    let mut last = -1.0;
    for us in (500..=2500).step_by(50) {
        let mut q = CENTRE;
        q[5] = us as f32;
        let p = pose(q);
        assert!(p.opening_mm >= last, "{us}");
        let gap = norm(sub(p.finger_tips[0], p.finger_tips[1])) - 2.0 * FINGER_HALF_MM;
        assert!((gap - p.opening_mm).abs() < 1e-3);
        last = p.opening_mm;
    }
    let mut q = CENTRE;
    q[5] = 600.0;
    assert_eq!(pose(q).opening_mm, 0.0);
    q[5] = 2400.0;
    assert_eq!(pose(q).opening_mm, MAX_OPENING_MM);
    q[5] = 1500.0;
    assert!((pose(q).opening_mm - 16.0).abs() < 1e-4);
}

#[test]
fn wrist_rotate_turns_the_finger_axis() {
    let c = pose(CENTRE);
    assert!(close(c.open_axis, [0.0, 1.0, 0.0]));
    let mut q = CENTRE;
    q[4] = 1350.0 + 1000.0; // +90°
    let p = pose(q);
    assert!(close(p.open_axis, [0.0, 0.0, 1.0]), "{:?}", p.open_axis);
    assert!(close(p.tip, c.tip));
}
