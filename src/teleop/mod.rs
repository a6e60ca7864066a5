//! Teleoperation: an operator's input device moves the gripper, through the inverse
//! kinematics, the way the paper's demonstrator's hand moved it.
//!
//! # Operator's manual
//! The input gives *velocities* of the gripper, in the table's frame: x (away from the
//! base), y (to the left), z (up), the gripper's pitch and its roll, and the fingers'
//! opening. Every control tick [`Teleop::step`] moves a target pose by velocity × time,
//! keeps it inside the workspace box ([`TeleopConfig`]), and solves the inverse
//! kinematics (`servo::ik`); a target the arm cannot reach, or that would put a joint
//! outside the board's limits, is not taken — the arm stays at the last pose it could
//! reach, and the operator backs out of the corner. The safety stage still limits every
//! command. When no input has arrived for [`TeleopConfig::hold_after`], the velocities are
//! zero: the arm holds (a dropped SSH session or an unplugged pad never leaves it
//! moving).
//!
//! Devices ([`TeleopInput`]):
//! - a gamepad through evdev ([`gamepad`]): left stick x/y, right stick up/down z and
//!   left/right roll, D-pad up/down pitch, shoulder buttons close (L) / open (R) the
//!   fingers; A starts/stops an episode, B discards the last one, Y marks success, X
//!   failure, Select picks the next task, Start homes the arm. Hot-plugged: unplugged, it
//!   holds and reconnects every second.
//! - the keyboard of a plain terminal ([`keyboard`], raw mode, works over SSH): `w`/`s`
//!   x, `a`/`d` y, `r`/`f` z, `t`/`g` pitch, `q`/`e` roll, `z`/`c` close/open; a key moves
//!   for [`keyboard::KEY_HOLD`] after each press (so a held key, which the terminal
//!   repeats, moves continuously), space stops all motion; Enter starts/stops an
//!   episode, Backspace discards the last one, `y`/`n` mark success/failure, `1`–`9`
//!   pick the task, `h` homes, Esc or Ctrl-C quits.
//! - [`scripted`]: timed events, the simulated twin for tests.

pub mod gamepad;
pub mod keyboard;
pub mod scripted;

use crate::servo::ik::{IkError, Target};
use crate::servo::kinematics::{ArmModel, MAX_OPENING_MM};
use std::time::Duration;
use thiserror::Error;

/// What the operator does besides moving the arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Start an episode, or end the one being recorded (kept).
    StartStop,
    /// Discard the last episode (or the one being recorded).
    Discard,
    /// Mark the episode a success.
    MarkSuccess,
    /// Mark the episode a failure.
    MarkFailure,
    /// Choose task k (1-based).
    Task(u8),
    /// The next task.
    NextTask,
    /// Move the arm home.
    Home,
    /// Leave.
    Quit,
}

/// The operator's input at one moment: velocities in −1..=1 of full speed, and actions.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Input {
    /// x, y, z, pitch, roll: −1..=1 of the configured speeds.
    pub velocity: [f32; 5],
    /// Fingers: −1 (close) ..= 1 (open) of the configured speed.
    pub grip: f32,
    /// Actions since the last poll (at most 8; more are dropped).
    pub actions: heapless::Vec<Action, 8>,
    /// When the device last reported anything (the loop's clock).
    pub last_event: Option<Duration>,
}

/// An input device for teleoperation.
pub trait TeleopInput: Send {
    /// The device's name, for messages.
    fn name(&self) -> &str;
    /// The input now (`now`: the loop's clock). Never blocks; a device that is gone
    /// reports no motion (and reconnects if it can).
    fn poll(&mut self, now: Duration) -> Result<Input, TeleopError>;
}

/// A teleoperation device failure.
#[derive(Debug, Error)]
pub enum TeleopError {
    /// The device could not be opened or read.
    #[error("teleoperation device {device}: {what}: {source} ({hint})")]
    Device {
        /// The device (path or name).
        device: String,
        /// What was being done.
        what: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
        /// What to do about it.
        hint: &'static str,
    },
    /// No gamepad was found.
    #[error(
        "no gamepad found under /dev/input (plug one in, name one with teleop.device, or use --keyboard)"
    )]
    NoGamepad,
}

/// How fast the operator's input moves the gripper, and where it may go.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TeleopConfig {
    /// Full-stick speed of the tip, mm/s.
    pub speed_mm_s: f32,
    /// Full-stick pitch rate, rad/s.
    pub pitch_rad_s: f32,
    /// Full-stick roll rate, rad/s.
    pub roll_rad_s: f32,
    /// Fingers' speed, mm/s.
    pub grip_mm_s: f32,
    /// No input for this long → hold.
    pub hold_after: Duration,
    /// The tip stays inside `[x0, y0, z0, x1, y1, z1]`, mm.
    pub workspace: [f32; 6],
}

impl Default for TeleopConfig {
    fn default() -> TeleopConfig {
        TeleopConfig {
            speed_mm_s: 120.0,
            pitch_rad_s: 1.0,
            roll_rad_s: 1.5,
            grip_mm_s: 40.0,
            hold_after: Duration::from_millis(500),
            workspace: [60.0, -320.0, 5.0, 360.0, 320.0, 350.0],
        }
    }
}

/// `[teleop]` in the board config (optional): the device and how fast it moves the arm.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TeleopSection {
    /// The gamepad, `/dev/input/event*` (default: the first gamepad found, else the
    /// keyboard of the terminal `armpilot record` runs in).
    pub device: Option<std::path::PathBuf>,
    /// Full-stick speed of the gripper tip, mm/s.
    pub speed_mm_s: f32,
    /// No input for this long → the arm holds, ms.
    pub hold_after_ms: u64,
}

impl Default for TeleopSection {
    fn default() -> TeleopSection {
        TeleopSection {
            device: None,
            speed_mm_s: 120.0,
            hold_after_ms: 500,
        }
    }
}

impl TeleopSection {
    /// Check the speeds; the error names the field.
    pub fn validate(&self) -> Result<(), crate::field::FieldError> {
        if !(self.speed_mm_s.is_finite() && self.speed_mm_s > 0.0 && self.speed_mm_s <= 500.0) {
            return Err(crate::field::FieldError::new(
                "teleop.speed_mm_s",
                "a speed in (0, 500] mm/s",
            ));
        }
        if !(50..=5000).contains(&self.hold_after_ms) {
            return Err(crate::field::FieldError::new(
                "teleop.hold_after_ms",
                "50..=5000 ms",
            ));
        }
        Ok(())
    }

    /// The teleoperation's settings from this section.
    pub fn config(&self) -> TeleopConfig {
        TeleopConfig {
            speed_mm_s: self.speed_mm_s,
            hold_after: Duration::from_millis(self.hold_after_ms),
            ..TeleopConfig::default()
        }
    }
}

/// Input → gripper pose → pulses, one control tick at a time.
#[derive(Debug, Clone)]
pub struct Teleop {
    cfg: TeleopConfig,
    model: ArmModel,
    target: Target,
    pulses: [f32; 6],
    blocked: Option<IkError>,
}

impl Teleop {
    /// Start at the pose `pulses` (µs, `JOINT_NAMES` order: where the arm is).
    pub fn new(cfg: TeleopConfig, model: ArmModel, pulses: [f32; 6]) -> Teleop {
        let a = model.angles(|ch| {
            (0..6)
                .find(|i| model.channel(*i) == Some(ch))
                .map(|i| pulses[i])
        });
        Teleop {
            cfg,
            target: crate::servo::ik::target_at(&a),
            model,
            pulses,
            blocked: None,
        }
    }

    /// The pose the arm is commanded to.
    pub fn target(&self) -> &Target {
        &self.target
    }
    /// Why the last step did not move (out of reach, a joint limit), if it did not.
    pub fn blocked(&self) -> Option<&IkError> {
        self.blocked.as_ref()
    }

    /// Jump to the pose of `pulses` (after homing).
    pub fn reset(&mut self, pulses: [f32; 6]) {
        *self = Teleop::new(self.cfg, self.model.clone(), pulses);
    }

    /// Whether `input` moves the arm at `now`: a velocity or the fingers' away from zero,
    /// reported within `hold_after` (what `record --assist` takes as the operator taking
    /// over).
    pub fn moves(&self, now: Duration, input: &Input) -> bool {
        let fresh = input
            .last_event
            .is_some_and(|t| now.saturating_sub(t) <= self.cfg.hold_after);
        let live = |x: f32| x.is_finite() && x != 0.0;
        fresh && (input.velocity.iter().any(|&v| live(v)) || live(input.grip))
    }

    /// Move by `input` for `dt` (held when the input is older than `hold_after`) and give
    /// the pulses (µs, `JOINT_NAMES` order) of the new pose, or of the last pose the arm
    /// could reach.
    pub fn step(&mut self, dt: Duration, now: Duration, input: &Input) -> [f32; 6] {
        let fresh = input
            .last_event
            .is_some_and(|t| now.saturating_sub(t) <= self.cfg.hold_after);
        if !fresh {
            return self.pulses;
        }
        let dt = dt.as_secs_f32().min(0.2);
        let c = &self.cfg;
        let v = input.velocity.map(|x| {
            if x.is_finite() {
                x.clamp(-1.0, 1.0)
            } else {
                0.0
            }
        });
        let w = &c.workspace;
        let mut t = self.target;
        for k in 0..3 {
            t.tip[k] = bounded(t.tip[k], v[k] * c.speed_mm_s * dt, w[k], w[k + 3]);
        }
        t.pitch = bounded(
            t.pitch,
            v[3] * c.pitch_rad_s * dt,
            -std::f32::consts::FRAC_PI_2,
            0.5,
        );
        t.roll = bounded(t.roll, v[4] * c.roll_rad_s * dt, -1.5, 1.5);
        let g = if input.grip.is_finite() {
            input.grip.clamp(-1.0, 1.0)
        } else {
            0.0
        };
        t.opening_mm = (t.opening_mm + g * c.grip_mm_s * dt).clamp(0.0, MAX_OPENING_MM);
        match self.model.solve(&t) {
            Ok(p) => {
                self.target = t;
                self.pulses = p;
                self.blocked = None;
            }
            Err(e) => self.blocked = Some(e),
        }
        self.pulses
    }
}

/// `x + dx` kept within `lo..=hi` — or, when `x` is already outside (the arm was put
/// there by something else: `record --assist`'s policy), no further out than `x`: the
/// operator can move back in, never out, and taking the arm over does not make it jump.
fn bounded(x: f32, dx: f32, lo: f32, hi: f32) -> f32 {
    (x + dx).clamp(lo.min(x), hi.max(x))
}

#[cfg(test)]
mod tests;
