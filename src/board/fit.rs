//! Does a bundle fit this robot? Checked before a bundle is installed or run (by the one
//! `pipeline::prepare`).

use super::BoardConfig;
use crate::model::Manifest;
use thiserror::Error;

/// Why a bundle does not fit this robot.
#[derive(Debug, Error, PartialEq)]
pub enum CompatError {
    /// The model's joint names are not the board's.
    #[error(
        "bundle joints {model:?} do not match the board's joints {board:?} (same names, any order)"
    )]
    Joints {
        /// The model's joint names, sorted.
        model: Vec<String>,
        /// The board's joint names, sorted.
        board: Vec<String>,
    },
    /// The model's task count differs from the board's GPIO task buttons.
    #[error("bundle has {model} tasks but the board has {board} task buttons")]
    Tasks {
        /// Tasks in the manifest.
        model: usize,
        /// Task buttons on the board.
        board: usize,
    },
    /// A joint's pulse mapping for `y` in `[0, 1]` lies wholly outside the board's limits.
    #[error(
        "joint {joint}: the model's pulse mapping gives {lo:.0}..{hi:.0} µs for y in [0, 1], which does not overlap the board's limits {min}..{max} µs"
    )]
    Pulse {
        /// The joint's name.
        joint: String,
        /// Lowest pulse the mapping gives, µs.
        lo: f32,
        /// Highest pulse the mapping gives, µs.
        hi: f32,
        /// The board's `min_us` for the joint.
        min: u16,
        /// The board's `max_us` for the joint.
        max: u16,
    },
}

/// The model's joints, by name, must be the board's joints; one task button per task
/// (where the board has GPIO buttons); and each joint's pulse mapping must reach into
/// the board's limits (a mapping that cannot is a wrong bundle, not something to clamp).
pub fn check(m: &Manifest, board: &BoardConfig) -> Result<(), CompatError> {
    let mut model: Vec<String> = m.joints.iter().map(|j| j.name.clone()).collect();
    let mut names: Vec<String> = board.arm.joints.iter().map(|j| j.name.clone()).collect();
    model.sort();
    names.sort();
    if model != names {
        return Err(CompatError::Joints {
            model,
            board: names,
        });
    }
    let buttons = board.buttons.task_pins.len();
    if board.buttons.backend == crate::buttons::ButtonBackend::Gpio && buttons != m.tasks.len() {
        return Err(CompatError::Tasks {
            model: m.tasks.len(),
            board: buttons,
        });
    }
    for j in &m.joints {
        let b = &board.arm.joints[board.arm.joint_index(&j.name).unwrap_or(0)];
        let (a, c) = (j.to_pulse(0.0), j.to_pulse(1.0));
        let (lo, hi) = (a.min(c), a.max(c));
        if hi < f32::from(b.min_us) || lo > f32::from(b.max_us) {
            return Err(CompatError::Pulse {
                joint: j.name.clone(),
                lo,
                hi,
                min: b.min_us,
                max: b.max_us,
            });
        }
    }
    Ok(())
}
