//! AL5D inverse kinematics, closed form: gripper tip position, pitch, wrist roll and
//! opening → joint angles → pulses, inside the board's joint limits.
//!
//! The inverse of [`kinematics`](super::kinematics) (same frame, units and joint
//! conventions): the base turns towards the target, the gripper's axis is given its
//! pitch, which puts the wrist axis at `tip − GRIPPER_MM · axis`, and the shoulder and
//! elbow reach the wrist by the law of cosines, elbow up (the forearm bent down from the
//! humerus, as the AL5D is used on a table). The wrist takes what is left of the pitch.
//! [`ArmModel::pulses`] turns the angles into µs with the board's calibration and refuses
//! a pulse outside a joint's `min_us..=max_us`.
//!
//! One implementation for the scripted demonstrators in the simulator and for
//! teleoperation on the real arm (the end effector follows the operator's hand).

use super::kinematics::{
    ArmModel, BASE_HEIGHT_MM, CENTRE_POSE, GRIPPER_MM, HUMERUS_MM, JointAngles, MAX_OPENING_MM,
    RAD_PER_US, ULNA_MM,
};
use thiserror::Error;

/// A gripper pose in the world frame (mm, radians; see the kinematics module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Point on the gripper axis between the fingertips, mm.
    pub tip: [f32; 3],
    /// Elevation of the gripper axis above the horizontal (−π/2: pointing straight down).
    pub pitch: f32,
    /// Roll of the gripper about its axis (0: fingers open sideways).
    pub roll: f32,
    /// Gap between the fingers, mm (0..=32).
    pub opening_mm: f32,
}

/// Why a target cannot be reached.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum IkError {
    /// Not a finite pose.
    #[error("target {0:?} is not finite")]
    NotFinite(Target),
    /// The wrist point is farther from (or nearer to) the shoulder than the arm reaches.
    #[error(
        "target tip {tip:?} (pitch {pitch_deg:.0}°) is out of reach: the wrist would be {distance_mm:.0} mm from the shoulder, the arm reaches {min_mm:.0}..={max_mm:.0} mm"
    )]
    Unreachable {
        /// The tip asked for, mm.
        tip: [f32; 3],
        /// The pitch asked for, degrees.
        pitch_deg: f32,
        /// Shoulder → wrist distance it needs, mm.
        distance_mm: f32,
        /// Nearest the wrist can come to the shoulder, mm.
        min_mm: f32,
        /// Farthest the wrist reaches, mm.
        max_mm: f32,
    },
    /// Reachable geometrically, but a joint would leave the board's limits.
    #[error(
        "target tip {tip:?}: joint {joint} would need {pulse_us:.0} µs, outside its limits {min_us}..={max_us} µs (arm.joints in the board config)"
    )]
    OutsideLimits {
        /// The tip asked for, mm.
        tip: [f32; 3],
        /// The joint's name.
        joint: &'static str,
        /// The pulse it would need, µs.
        pulse_us: f32,
        /// The board's lower limit, µs.
        min_us: u16,
        /// The board's upper limit, µs.
        max_us: u16,
    },
    /// The board config has no joint of this name.
    #[error("joint {0} is not in the board config")]
    MissingJoint(&'static str),
}

/// Joint angles that put the gripper at `t` (limits not checked: see [`ArmModel::pulses`]).
pub fn inverse(t: &Target) -> Result<JointAngles, IkError> {
    let finite = t.tip.iter().all(|v| v.is_finite())
        && t.pitch.is_finite()
        && t.roll.is_finite()
        && t.opening_mm.is_finite();
    if !finite {
        return Err(IkError::NotFinite(*t));
    }
    let [x, y, z] = t.tip;
    let base = y.atan2(x);
    let r = x.hypot(y);
    // The wrist axis in the arm's vertical plane, relative to the shoulder axis.
    let (sp, cp) = t.pitch.sin_cos();
    let dr = r - GRIPPER_MM * cp;
    let dz = z - GRIPPER_MM * sp - BASE_HEIGHT_MM;
    let d = dr.hypot(dz);
    let (min, max) = ((HUMERUS_MM - ULNA_MM).abs(), HUMERUS_MM + ULNA_MM);
    if !(min..=max).contains(&d) {
        return Err(IkError::Unreachable {
            tip: t.tip,
            pitch_deg: t.pitch.to_degrees(),
            distance_mm: d,
            min_mm: min,
            max_mm: max,
        });
    }
    let cos_q = ((d * d - HUMERUS_MM * HUMERUS_MM - ULNA_MM * ULNA_MM)
        / (2.0 * HUMERUS_MM * ULNA_MM))
        .clamp(-1.0, 1.0);
    let elbow = -cos_q.acos();
    let shoulder = dz.atan2(dr) - (ULNA_MM * elbow.sin()).atan2(HUMERUS_MM + ULNA_MM * elbow.cos());
    Ok(JointAngles {
        base,
        shoulder,
        elbow,
        wrist: t.pitch - shoulder - elbow,
        wrist_rotate: t.roll,
        gripper_mm: t.opening_mm.clamp(0.0, MAX_OPENING_MM),
    })
}

/// The gripper pose that joint angles `a` give (the forward direction of [`inverse`]).
pub fn target_at(a: &JointAngles) -> Target {
    Target {
        tip: super::kinematics::forward(a).tip,
        pitch: a.shoulder + a.elbow + a.wrist,
        roll: a.wrist_rotate,
        opening_mm: a.gripper_mm,
    }
}

impl ArmModel {
    /// The pulses (µs, in `JOINT_NAMES` order) that give `a`, each inside the board's
    /// limits; an error names the first joint that would leave them.
    pub fn pulses(&self, a: &JointAngles, tip: [f32; 3]) -> Result<[f32; 6], IkError> {
        // Offsets from the zero pose in µs, the inverse of `ArmModel::angles`.
        let d = [
            (a.base - CENTRE_POSE.base) / RAD_PER_US,
            (CENTRE_POSE.shoulder - a.shoulder) / RAD_PER_US,
            (a.elbow - CENTRE_POSE.elbow) / RAD_PER_US,
            (a.wrist - CENTRE_POSE.wrist) / RAD_PER_US,
            (a.wrist_rotate - CENTRE_POSE.wrist_rotate) / RAD_PER_US,
        ];
        let mut out = [0.0; 6];
        for (i, name) in super::kinematics::JOINT_NAMES.iter().enumerate() {
            let cal = self.calibration(i).ok_or(IkError::MissingJoint(name))?;
            let pulse = if i == 5 {
                cal.min + a.gripper_mm / MAX_OPENING_MM * (cal.max - cal.min)
            } else {
                cal.centre + d[i]
            };
            if !(cal.min..=cal.max).contains(&pulse) {
                return Err(IkError::OutsideLimits {
                    tip,
                    joint: name,
                    pulse_us: pulse,
                    min_us: cal.min as u16,
                    max_us: cal.max as u16,
                });
            }
            out[i] = pulse;
        }
        Ok(out)
    }

    /// [`inverse`] then [`ArmModel::pulses`]: the pulses that put the gripper at `t`.
    pub fn solve(&self, t: &Target) -> Result<[f32; 6], IkError> {
        self.pulses(&inverse(t)?, t.tip)
    }
}

#[cfg(test)]
mod tests;
