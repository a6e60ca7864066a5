//! AL5D forward kinematics: servo pulses → joint angles → 3-D points of the links.
//!
//! # Frame and units
//! Millimetres and radians. The origin is the centre of the base's footprint on the table;
//! `+x` is forward (where the arm reaches with the base at its centre pulse), `+y` is the
//! arm's left, `+z` is up.
//!
//! # Dimensions (approximations)
//! The link lengths are Lynxmotion's AL5D numbers as used by the widely copied AL5D
//! inverse-kinematics sketches (circuits@home, "Robotic arm inverse kinematics on
//! Arduino": base height 2.65 in ≈ 67 mm, humerus 5.75 in ≈ 146 mm, ulna 7.375 in ≈
//! 187 mm). Wrist axis → fingertip is taken as 86 mm for the standard gripper (the
//! sketches use ~100 mm, measured to a different point; the simulator only needs a
//! plausible length). The shoulder axis is put straight above the base centre; the real
//! one sits a few mm off it, which the simulator ignores.
//!
//! # Pulse → angle
//! Every joint turns [`RAD_PER_US`] (π/2000, i.e. 0.09°/µs, 2000 µs ≈ 180°) away from the
//! pose it has at its `centre_us` in the board config:
//!
//! | joint        | angle at `centre_us` (the zero pose)           | more µs →                 |
//! |--------------|------------------------------------------------|---------------------------|
//! | base         | 0: facing `+x`                                 | turns left (`+x` → `+y`)  |
//! | shoulder     | humerus straight up (elevation π/2)            | leans forward, down       |
//! | elbow        | forearm at −π/2 to the humerus (horizontal)    | straightens (forearm up)  |
//! | wrist        | gripper in line with the forearm               | tilts the gripper up      |
//! | wrist_rotate | 0: the fingers open sideways (along ±y at base 0) | rolls the gripper      |
//! | gripper      | opening `(p − min)/(max − min)` · 32 mm, clamped | opens                  |
//!
//! So the centre pose is an upright "Γ": humerus vertical, forearm and gripper level and
//! pointing forward, the fingertips ≈ 273 mm out and ≈ 213 mm up. The directions are the
//! simulator's convention; on a real arm they depend on how each servo horn is mounted
//! (check with `armpilot servo jog`). What matters here is that the mapping is fixed,
//! monotone, and centred where the board config says.
//!
//! A joint missing from the config sits at its zero pose; a channel with no pulse (never
//! commanded, or released) is drawn at its `centre_us`.

use crate::servo::ArmConfig;
use std::f32::consts::{FRAC_PI_2, PI};

/// A point or direction in the world frame, millimetres.
pub type Vec3 = [f32; 3];

/// Table to shoulder axis.
pub const BASE_HEIGHT_MM: f32 = 67.0;
/// Shoulder axis to elbow axis.
pub const HUMERUS_MM: f32 = 146.0;
/// Elbow axis to wrist axis.
pub const ULNA_MM: f32 = 187.0;
/// Wrist axis to the fingertips.
pub const GRIPPER_MM: f32 = 86.0;
/// Wrist axis to where the fingers leave the gripper body (drawing only).
pub const PALM_MM: f32 = 38.0;
/// Finger half thickness: the fingers' centre lines sit this far outside the gap.
pub const FINGER_HALF_MM: f32 = 4.0;
/// Gripper opening at `max_us`.
pub const MAX_OPENING_MM: f32 = 32.0;
/// 0.09°/µs.
pub const RAD_PER_US: f32 = PI / 2000.0;

/// Joints in the order [`ArmModel`] keeps them (the model's joint names).
pub const JOINT_NAMES: [&str; 6] = [
    "base",
    "shoulder",
    "elbow",
    "wrist",
    "wrist_rotate",
    "gripper",
];

/// Joint angles (see the module table for their meaning).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointAngles {
    /// Yaw of the whole arm about `+z`.
    pub base: f32,
    /// Elevation of the humerus above the horizontal.
    pub shoulder: f32,
    /// Forearm relative to the humerus (0 = straight, negative = bent forward/down).
    pub elbow: f32,
    /// Gripper axis relative to the forearm.
    pub wrist: f32,
    /// Roll of the gripper about its own axis.
    pub wrist_rotate: f32,
    /// Gap between the fingers, mm.
    pub gripper_mm: f32,
}

/// The zero pose (every joint at its `centre_us`).
pub const CENTRE_POSE: JointAngles = JointAngles {
    base: 0.0,
    shoulder: FRAC_PI_2,
    elbow: -FRAC_PI_2,
    wrist: 0.0,
    wrist_rotate: 0.0,
    gripper_mm: 0.0,
};

/// Where the arm's parts are, world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmPoints {
    /// Base centre on the table.
    pub base: Vec3,
    /// Shoulder axis, [`BASE_HEIGHT_MM`] above the base centre.
    pub shoulder: Vec3,
    /// Elbow axis.
    pub elbow: Vec3,
    /// Wrist axis.
    pub wrist: Vec3,
    /// On the gripper axis where the fingers start.
    pub palm: Vec3,
    /// On the gripper axis between the fingertips.
    pub tip: Vec3,
    /// The fingers' centre lines: root and tip of each.
    pub finger_roots: [Vec3; 2],
    /// The fingertips: the tip of each finger's centre line.
    pub finger_tips: [Vec3; 2],
    /// Unit direction from finger 1 to finger 0.
    pub open_axis: Vec3,
    /// Gap between the fingers, mm.
    pub opening_mm: f32,
}

/// One joint's calibration: its channel and `min_us`/`centre_us`/`max_us` as floats.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Cal {
    pub(crate) channel: u8,
    pub(crate) min: f32,
    pub(crate) centre: f32,
    pub(crate) max: f32,
}

impl Cal {
    /// The gripper's opening at pulse `p`, mm (clamped to `0..=MAX_OPENING_MM`).
    fn opening_mm(&self, p: f32) -> f32 {
        ((p - self.min) / (self.max - self.min)).clamp(0.0, 1.0) * MAX_OPENING_MM
    }
}

/// The pulse → angle calibration of one arm, from its board config.
#[derive(Debug, Clone)]
pub struct ArmModel {
    joints: [Option<Cal>; 6],
}

impl ArmModel {
    /// Finds the six AL5D joints by name; joints with other names are ignored.
    pub fn new(arm: &ArmConfig) -> ArmModel {
        let mut joints = [None; 6];
        for (slot, name) in joints.iter_mut().zip(JOINT_NAMES) {
            *slot = arm.joints.iter().find(|j| j.name == name).map(|j| Cal {
                channel: j.channel,
                min: f32::from(j.min_us),
                centre: f32::from(j.centre_us),
                max: f32::from(j.max_us),
            });
        }
        ArmModel { joints }
    }

    /// The calibration of joint `i` (in [`JOINT_NAMES`] order), if configured.
    pub(crate) fn calibration(&self, i: usize) -> Option<Cal> {
        self.joints.get(i).copied().flatten()
    }

    /// The SSC-32U channel of joint `i` (in [`JOINT_NAMES`] order), if configured.
    pub fn channel(&self, i: usize) -> Option<u8> {
        self.joints.get(i).copied().flatten().map(|c| c.channel)
    }

    /// The fingers' opening at gripper pulse `p` (µs), mm; 0 without a gripper.
    pub fn opening_mm(&self, p: f32) -> f32 {
        self.joints[5].map_or(0.0, |c| c.opening_mm(p))
    }

    /// Angles for the pulses `pulse(channel)` returns (µs).
    pub fn angles(&self, pulse: impl Fn(u8) -> Option<f32>) -> JointAngles {
        // Offset from centre in radians; 0 for a missing joint or a silent channel.
        let d = |i: usize| {
            self.joints[i].map_or(0.0, |c| match pulse(c.channel) {
                Some(p) if p.is_finite() => (p - c.centre) * RAD_PER_US,
                _ => 0.0,
            })
        };
        let gripper_mm = self.joints[5].map_or(0.0, |c| {
            let p = pulse(c.channel)
                .filter(|p| p.is_finite())
                .unwrap_or(c.centre);
            c.opening_mm(p)
        });
        JointAngles {
            base: CENTRE_POSE.base + d(0),
            shoulder: CENTRE_POSE.shoulder - d(1),
            elbow: CENTRE_POSE.elbow + d(2),
            wrist: CENTRE_POSE.wrist + d(3),
            wrist_rotate: CENTRE_POSE.wrist_rotate + d(4),
            gripper_mm,
        }
    }
}

/// The arm's home pulses in [`JOINT_NAMES`] order (1500 µs for a joint not configured).
pub fn home_pulses(arm: &ArmConfig) -> [f32; 6] {
    JOINT_NAMES.map(|n| {
        arm.joints
            .iter()
            .find(|j| j.name == n)
            .map_or(1500.0, |j| f32::from(j.home_us))
    })
}

/// Pulses in [`JOINT_NAMES`] order → the board's joint order (its home pulse for a board
/// joint that is not one of the six).
pub fn board_order(arm: &ArmConfig, p: &[f32; 6]) -> [f32; 8] {
    let mut out = [0.0; 8];
    for (k, j) in arm.joints.iter().enumerate().take(8) {
        out[k] = JOINT_NAMES
            .iter()
            .position(|n| *n == j.name)
            .map_or(f32::from(j.home_us), |i| p[i]);
    }
    out
}

/// Pulses in the board's joint order → [`JOINT_NAMES`] order (1500 µs for a name the
/// board lacks): the inverse of [`board_order`].
pub fn names_order(arm: &ArmConfig, pulses: &[u16]) -> [f32; 6] {
    JOINT_NAMES.map(|n| {
        arm.joints
            .iter()
            .position(|j| j.name == n)
            .and_then(|k| pulses.get(k))
            .map_or(1500.0, |&p| f32::from(p))
    })
}

/// Forward kinematics.
pub fn forward(a: &JointAngles) -> ArmPoints {
    let (sy, cy) = a.base.sin_cos();
    // A point (r, z) in the arm's vertical plane, and a direction in it.
    let at = |r: f32, z: f32| [r * cy, r * sy, z];
    let shoulder = [0.0, 0.0, BASE_HEIGHT_MM];
    let a1 = a.shoulder;
    let a2 = a1 + a.elbow;
    let a3 = a2 + a.wrist;
    let elbow = add(shoulder, at(HUMERUS_MM * a1.cos(), HUMERUS_MM * a1.sin()));
    let wrist = add(elbow, at(ULNA_MM * a2.cos(), ULNA_MM * a2.sin()));
    let axis = at(a3.cos(), a3.sin());
    let lateral = [-sy, cy, 0.0];
    let normal = at(-a3.sin(), a3.cos());
    let (sr, cr) = a.wrist_rotate.sin_cos();
    let open_axis = add(scale(lateral, cr), scale(normal, sr));
    let palm = add(wrist, scale(axis, PALM_MM));
    let tip = add(wrist, scale(axis, GRIPPER_MM));
    let off = scale(open_axis, a.gripper_mm / 2.0 + FINGER_HALF_MM);
    ArmPoints {
        base: [0.0; 3],
        shoulder,
        elbow,
        wrist,
        palm,
        tip,
        finger_roots: [add(palm, off), sub(palm, off)],
        finger_tips: [add(tip, off), sub(tip, off)],
        open_axis,
        opening_mm: a.gripper_mm,
    }
}

/// `a + b`.
pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
/// `a - b`.
pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
/// `a` times `k`.
pub fn scale(a: Vec3, k: f32) -> Vec3 {
    [a[0] * k, a[1] * k, a[2] * k]
}
/// Dot product.
pub fn dot(a: Vec3, b: Vec3) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
/// Cross product `a × b`.
pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
/// Euclidean length.
pub fn norm(a: Vec3) -> f32 {
    dot(a, a).sqrt()
}
/// `a` scaled to length 1 (`a` itself if it is zero).
pub fn unit(a: Vec3) -> Vec3 {
    let n = norm(a);
    if n > 0.0 { scale(a, 1.0 / n) } else { a }
}

#[cfg(test)]
mod tests;
