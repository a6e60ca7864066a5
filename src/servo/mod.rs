//! Servos: the Lynxmotion AL5D arm through its SSC-32U servo controller.
//!
//! # Operator's manual
//! - Device node: the SSC-32U's FTDI USB serial port, `/dev/ttyUSB0`; the udev rule in
//!   `board/99-armpilot.rules` gives it the stable name `/dev/ssc32`. The service user must
//!   be in the `dialout` group.
//! - Baud: the board ships at 9600 (the paper's roboinstruct-2 used it). Use 115200: a group
//!   move for six servos is ~40 bytes, i.e. ~42 ms on the wire at 9600 (10 bits per byte),
//!   which alone is a sixth of a 4 Hz tick and more than a 30 Hz one. Set the board's baud
//!   with its BAUD button (LEDs show the rate) and `serial.baud` to match.
//! - Power: the servos take their own 6 V supply on VS; never power them from the Pi. See
//!   `board/WIRING.md` for the VS/VL jumper.
//!
//! # Layers
//! - [`ServoBus`]: the SSC-32U command set (one trait, two backends: [`serial::SerialBus`]
//!   on a real port, and the emulator [`emulator::SimBus`] for the simulator and tests).
//! - [`protocol`]: the command grammar, encoded into fixed buffers.
//! - [`safety::SafetyStage`]: NaN/inf → hold, clamp to limits, limit the per-tick step.
//!   No model output reaches the bus without passing it.
//! - [`arm::Arm`]: what the control loop drives: joints by board order, handshake,
//!   homing, reconnect-and-rehome after a lost link.
//!
//! # Bring-up
//! `armpilot servo query | jog <joint> <µs> | home | release` (see `crate::cli::servo`)
//! talks to the board through the same [`arm::Arm`], so what works there works in the loop.
//!
//! # Kinematics
//! [`kinematics`] (pulses → joint angles → the arm's 3-D points) and [`ik`] (a gripper
//! pose → joint angles → pulses inside the board's limits, closed form) are the AL5D's
//! geometry, for the simulator's camera, its scripted demonstrators and teleoperation.
//!
//! # Errors
//! Every [`ServoError`] names the port (or `ssc32-emulator`) and the command. Link failures
//! ([`ServoError::is_link_failure`]: open, write, read, timeout) make the arm refuse commands
//! with [`ServoError::LinkDown`] until [`arm::Arm::try_recover`] has reconnected and re-homed.

pub mod arm;
#[cfg(feature = "sim")]
pub mod emulator;
pub mod ik;
pub mod kinematics;
pub mod protocol;
pub mod safety;
pub mod serial;

use crate::field::FieldError;
use serde::Deserialize;
use std::time::Duration;
use thiserror::Error;

/// SSC-32U channels 0..=31.
pub const CHANNELS: usize = 32;
/// Most joints an arm config may have (the AL5D has 6).
pub const MAX_ARM_JOINTS: usize = 8;

/// One servo in a group move.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServoTarget {
    /// SSC-32U channel (0..=31).
    pub channel: u8,
    /// Pulse width in µs (500..=2500 on the SSC-32U).
    pub pulse_us: u16,
    /// Optional per-servo speed limit in µs per second (`S`).
    pub speed_us_per_s: Option<u16>,
}

/// `Q`: is a move still in progress?
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MoveStatus {
    /// Every servo has reached its target (`.`).
    Done,
    /// A move is still in progress (`+`).
    Moving,
}

/// The SSC-32U command set. Implementations write whole commands, never partial ones.
pub trait ServoBus: Send {
    /// What to name in errors (the port path, or "ssc32-emulator").
    fn name(&self) -> &str;
    /// `VER`: the firmware version string (handshake and link check).
    fn version(&mut self) -> Result<heapless::String<64>, ServoError>;
    /// Group move `#<ch>P<pw>[S<spd>]…[T<ms>]\r`: all servos arrive together after `time_ms`.
    fn group_move(
        &mut self,
        targets: &[ServoTarget],
        time_ms: Option<u16>,
    ) -> Result<(), ServoError>;
    /// `Q`.
    fn move_status(&mut self) -> Result<MoveStatus, ServoError>;
    /// `QP<ch>`: the pulse width the board is outputting now, in µs (10 µs resolution).
    fn query_pulse(&mut self, channel: u8) -> Result<u16, ServoError>;
    /// `STOP <ch>`: stop a moving servo where it is.
    fn stop(&mut self, channel: u8) -> Result<(), ServoError>;
    /// `#<ch>P0`: stop sending pulses (the servo goes limp).
    fn release(&mut self, channel: u8) -> Result<(), ServoError>;
    /// Close and reopen the link (after a USB re-plug). Does not handshake.
    fn reconnect(&mut self) -> Result<(), ServoError>;
}

/// A servo bus or arm failure.
#[derive(Debug, Error)]
pub enum ServoError {
    /// The port could not be opened (or reopened by `reconnect()`).
    #[error(
        "servo bus {port}: cannot open: {source} (is the SSC-32U plugged in, and is the user in group dialout?)"
    )]
    Open {
        /// The port path (or `ssc32-emulator`).
        port: String,
        /// The error from opening it.
        source: serialport::Error,
    },
    /// Writing a command to the bus failed.
    #[error("servo bus {port}: write of {op} failed: {source} (link lost? check the USB cable)")]
    Write {
        /// The port path (or `ssc32-emulator`).
        port: String,
        /// The command being written.
        op: &'static str,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Reading an answer from the bus failed.
    #[error("servo bus {port}: read of {op} failed: {source}")]
    Read {
        /// The port path.
        port: String,
        /// The command whose answer was being read.
        op: &'static str,
        /// The I/O error.
        source: std::io::Error,
    },
    /// No answer arrived within the timeout.
    #[error(
        "servo bus {port}: no answer to {op} within {timeout:?} (wrong baud rate? the SSC-32U must match serial.baud)"
    )]
    Timeout {
        /// The port path (or `ssc32-emulator`).
        port: String,
        /// The command that went unanswered.
        op: &'static str,
        /// How long it waited.
        timeout: Duration,
    },
    /// `VER` answered something that is not an SSC-32 version string.
    #[error(
        "servo bus {port}: handshake failed: VER answered {answer:?}, expected a version string like \"SSC32-V2.50USB\""
    )]
    Handshake {
        /// The port path (or `ssc32-emulator`).
        port: String,
        /// What `VER` answered.
        answer: String,
    },
    /// An answer the command grammar does not allow.
    #[error("servo bus {port}: unexpected answer to {op}: {answer:?}")]
    BadAnswer {
        /// The port path (or `ssc32-emulator`).
        port: String,
        /// The command that was answered.
        op: &'static str,
        /// The answer received.
        answer: String,
    },
    /// A command with bad arguments, refused before anything was sent.
    #[error("servo command {op}: {what}")]
    Invalid {
        /// The command.
        op: &'static str,
        /// What is wrong with it.
        what: String,
    },
    /// A joint name that the board config's `[arm]` does not have.
    #[error("arm: joint {joint:?} is not in the board config")]
    UnknownJoint {
        /// The name asked for.
        joint: String,
    },
    /// The link is held down; the arm refuses commands until it has reconnected and re-homed.
    #[error("arm: link to {port} is down; reconnecting and re-homing before obeying commands")]
    LinkDown {
        /// The port path (or `ssc32-emulator`).
        port: String,
    },
    /// A move was still in progress (`Q` answered moving) when the wait ran out.
    #[error(
        "arm on {port}: {op} did not finish within {waited:?} (Q still answered \"moving\"; a stalled servo?)"
    )]
    MoveTimeout {
        /// The port path (or `ssc32-emulator`).
        port: String,
        /// The move being waited for.
        op: &'static str,
        /// How long it waited.
        waited: Duration,
    },
    /// A command before the arm's handshake and home move.
    #[error("arm on {port}: not started; the handshake and home move must run before {op}")]
    NotStarted {
        /// The port path (or `ssc32-emulator`).
        port: String,
        /// The command refused.
        op: &'static str,
    },
}

impl ServoError {
    /// A failure of the link itself (write, read, timeout, open): the arm marks the link down
    /// and reconnects. Other errors (bad input, a wrong answer) leave the link as it is.
    pub fn is_link_failure(&self) -> bool {
        matches!(
            self,
            ServoError::Open { .. }
                | ServoError::Write { .. }
                | ServoError::Read { .. }
                | ServoError::Timeout { .. }
        )
    }

    /// The link is down: it failed just now, or the arm already holds it down and
    /// refuses commands until it has reconnected and re-homed.
    pub fn is_link_down(&self) -> bool {
        self.is_link_failure() || matches!(self, ServoError::LinkDown { .. })
    }
}

/// `[serial]` in the board config.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SerialConfig {
    /// Device node, e.g. `/dev/ssc32`.
    pub port: String,
    /// 9600 (factory), 38400 or 115200 (recommended).
    pub baud: u32,
    /// How long to wait for an answer to VER/Q/QP.
    #[serde(default = "default_timeout_ms")]
    pub timeout_ms: u64,
    /// Wait between reconnect attempts when the link is lost.
    #[serde(default = "default_reconnect_ms")]
    pub reconnect_interval_ms: u64,
}

fn default_timeout_ms() -> u64 {
    200
}
fn default_reconnect_ms() -> u64 {
    1000
}

/// One joint in `[[arm.joints]]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointConfig {
    /// Must match the model's joint names (base, shoulder, elbow, wrist, wrist_rotate, gripper).
    pub name: String,
    /// SSC-32U channel the servo is on (0..=31).
    pub channel: u8,
    /// Lowest pulse width allowed, in µs (500 or more).
    pub min_us: u16,
    /// Pulse width of the joint's zero pose, in µs (the simulator's reference).
    pub centre_us: u16,
    /// Highest pulse width allowed, in µs (2500 or less).
    pub max_us: u16,
    /// Pulse width of the home pose, in µs.
    pub home_us: u16,
}

/// `[arm]` in the board config.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    /// Top speed of any joint under control (model, teleoperation, recording), in µs of
    /// pulse per second: the SSC-32U's own speed unit. Each tick a joint may move at most
    /// this × the tick's period, so the limit means the same at 30 Hz (teleoperation) as at
    /// a model's 4 Hz.
    pub max_speed_us_per_s: u16,
    /// Speed of homing moves (start-up, stop, shutdown), in µs per second.
    pub home_speed_us_per_s: u16,
    /// Release (go limp) after homing at shutdown. Off by default: a limp AL5D drops its arm.
    #[serde(default)]
    pub release_on_shutdown: bool,
    /// The joints, in board order (1..=[`MAX_ARM_JOINTS`]).
    pub joints: Vec<JointConfig>,
}

const VALID_BAUDS: [u32; 4] = [9600, 38400, 57600, 115200];

/// The largest change of a pulse in one tick, whatever the speed and period: a servo's
/// whole range (500..=2500 µs).
pub const MAX_STEP_US: u16 = 2000;

/// The largest `arm.max_speed_us_per_s` accepted: a servo's whole range in a tenth of a
/// second, faster than any hobby servo turns (more would turn the limit off).
pub const MAX_SPEED_US_PER_S: u16 = 20_000;

impl SerialConfig {
    /// Check the port, baud rate and timeout.
    pub fn validate(&self) -> Result<(), FieldError> {
        if self.port.is_empty() {
            return Err(FieldError::new(
                "serial.port",
                "a device path such as /dev/ssc32",
            ));
        }
        if !VALID_BAUDS.contains(&self.baud) {
            return Err(FieldError::new(
                "serial.baud",
                format!("one of the SSC-32U rates {VALID_BAUDS:?}"),
            ));
        }
        if self.timeout_ms == 0 || self.timeout_ms > 10_000 {
            return Err(FieldError::new("serial.timeout_ms", "1..=10000"));
        }
        Ok(())
    }
}

impl ArmConfig {
    /// Check the step, speed and every joint's channel and limits.
    pub fn validate(&self) -> Result<(), FieldError> {
        if self.joints.is_empty() || self.joints.len() > MAX_ARM_JOINTS {
            return Err(FieldError::new(
                "arm.joints",
                format!("1..={MAX_ARM_JOINTS} joints"),
            ));
        }
        if self.max_speed_us_per_s == 0 || self.max_speed_us_per_s > MAX_SPEED_US_PER_S {
            return Err(FieldError::new(
                "arm.max_speed_us_per_s",
                format!(
                    "a speed of 1..={MAX_SPEED_US_PER_S} µs per second ({MAX_SPEED_US_PER_S} is a servo's whole range in 0.1 s: more would turn the limit off)"
                ),
            ));
        }
        if self.home_speed_us_per_s == 0 {
            return Err(FieldError::new(
                "arm.home_speed_us_per_s",
                "a speed > 0 µs/s",
            ));
        }
        for (i, j) in self.joints.iter().enumerate() {
            let f = |k: &str| format!("arm.joints[{i}].{k}");
            if usize::from(j.channel) >= CHANNELS {
                return Err(FieldError::new(
                    f("channel"),
                    format!("0..={}", CHANNELS - 1),
                ));
            }
            if !(500 <= j.min_us && j.min_us < j.max_us && j.max_us <= 2500) {
                return Err(FieldError::new(
                    f("min_us"),
                    "500 <= min_us < max_us <= 2500",
                ));
            }
            if !(j.min_us..=j.max_us).contains(&j.centre_us) {
                return Err(FieldError::new(
                    f("centre_us"),
                    format!("{}..={}", j.min_us, j.max_us),
                ));
            }
            if !(j.min_us..=j.max_us).contains(&j.home_us) {
                return Err(FieldError::new(
                    f("home_us"),
                    format!("{}..={}", j.min_us, j.max_us),
                ));
            }
            for k in &self.joints[..i] {
                if k.name == j.name {
                    return Err(FieldError::new(
                        f("name"),
                        "a name not used by another joint",
                    ));
                }
                if k.channel == j.channel {
                    return Err(FieldError::new(
                        f("channel"),
                        "a channel not used by another joint",
                    ));
                }
            }
        }
        Ok(())
    }

    /// Index of the joint named `name` in `joints`.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }
}
