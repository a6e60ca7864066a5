//! `armpilot servo jog | home | release | query`: bring-up and calibration of the arm.
//!
//! # Operator's manual
//! Stop the service first (`systemctl stop armpilot`): the port is opened exclusively.
//! - `armpilot servo query`: firmware version, then each joint's channel, the pulse the board
//!   outputs now (`-` if none) and its limits.
//! - `armpilot servo jog base 1700`: move one joint slowly (at `arm.home_speed_us_per_s`) to
//!   a pulse. A pulse outside the joint's `min_us..=max_us` is refused, not clamped: widen
//!   the limit in the config first if the arm really can go there. Use this to find each
//!   joint's limits: jog towards the end stop in small steps, note the last safe pulse.
//! - `armpilot servo home`: all joints to `home_us`, slowly.
//! - `armpilot servo release`: stop all pulses; the arm goes limp and **falls**: hold it.
//!
//! `--port` overrides `serial.port` (e.g. `--port /dev/ttyUSB0` before the udev rule is in).

use anyhow::{Context, Result, bail};
use armpilot::board::BoardConfig;
use armpilot::clock::MonotonicClock;
use armpilot::servo::ServoBus;
use armpilot::servo::arm::Arm;
use armpilot::servo::serial::SerialBus;
use std::path::PathBuf;

/// The board config on the robot.
pub const DEFAULT_CONFIG: &str = "/etc/armpilot/al5d.toml";

#[derive(Debug, Clone, clap::Args)]
pub struct ServoArgs {
    /// Board config ([serial] port and baud, [arm] joints and limits).
    #[arg(long, default_value = DEFAULT_CONFIG)]
    pub config: PathBuf,
    /// Serial port, overriding serial.port from the config.
    #[arg(long)]
    pub port: Option<String>,
    #[command(subcommand)]
    pub action: ServoAction,
}

#[derive(Debug, Clone, clap::Subcommand)]
pub enum ServoAction {
    /// Move one joint slowly to a pulse width (refused outside the joint's limits).
    Jog {
        /// Joint name from the config (base, shoulder, elbow, wrist, wrist_rotate, gripper).
        joint: String,
        /// Pulse width in µs.
        #[arg(allow_negative_numbers = true)]
        pulse_us: i64,
    },
    /// Move all joints slowly to their home pulses.
    Home,
    /// Stop sending pulses: the arm goes limp and falls.
    Release,
    /// Firmware version and the current pulse of every joint.
    Query,
}

pub fn run(args: ServoArgs) -> Result<()> {
    let mut board = BoardConfig::load(&args.config)?;
    if let Some(p) = &args.port {
        board.serial.port = p.clone();
    }
    let clock = MonotonicClock::new();
    // Refuse a bad jog before touching the port.
    let jog = match &args.action {
        ServoAction::Jog { joint, pulse_us } => Some(check_jog(&board, joint, *pulse_us)?),
        _ => None,
    };
    let bus = SerialBus::open(&board.serial)?;
    let mut arm = Arm::new(bus, board.arm.clone())?;
    arm.connect().context("servo handshake")?;
    match args.action {
        ServoAction::Jog { joint, .. } => {
            let (i, p) = jog.context("jog was checked")?;
            if arm.last_commanded()[i] == 0 {
                log::warn!(
                    "{joint} has no pulse yet: the SSC-32U moves it to {p} µs at full speed"
                );
            }
            let got = arm.jog(i, p, &clock)?;
            println!("{joint}: {got} µs");
        }
        ServoAction::Home => {
            arm.home(&clock)?;
            println!("homed: {}", pulses(arm.last_commanded()));
        }
        ServoAction::Release => {
            arm.release()?;
            println!("released: all joints limp");
        }
        ServoAction::Query => query(&mut arm)?,
    }
    Ok(())
}

/// `(joint index, pulse)` if `pulse_us` is within the joint's limits, else an error naming both.
fn check_jog(board: &BoardConfig, joint: &str, pulse_us: i64) -> Result<(usize, u16)> {
    let Some(i) = board.arm.joint_index(joint) else {
        let names: Vec<&str> = board.arm.joints.iter().map(|j| j.name.as_str()).collect();
        bail!(
            "no joint {joint:?} in the config; joints: {}",
            names.join(", ")
        );
    };
    let j = &board.arm.joints[i];
    match u16::try_from(pulse_us) {
        Ok(p) if (j.min_us..=j.max_us).contains(&p) => Ok((i, p)),
        _ => bail!(
            "refused: {pulse_us} µs is outside joint {joint:?}'s limits {}..={} µs (arm.joints[{i}] in the config)",
            j.min_us,
            j.max_us
        ),
    }
}

fn pulses(p: &[u16]) -> String {
    p.iter()
        .map(|v| v.to_string())
        .collect::<Vec<_>>()
        .join(" ")
}

fn query<B: ServoBus>(arm: &mut Arm<B>) -> Result<()> {
    println!("port     {}", arm.bus().name());
    println!("firmware {}", arm.firmware_version());
    let moving = arm.bus_mut().move_status()?;
    println!(
        "moving   {}",
        if moving == armpilot::servo::MoveStatus::Moving {
            "yes"
        } else {
            "no"
        }
    );
    println!(
        "{:<14} {:>7} {:>8} {:>6} {:>6} {:>6}",
        "joint", "channel", "pulse_us", "min", "home", "max"
    );
    let joints = arm.joints().to_vec();
    for j in &joints {
        let p = arm.bus_mut().query_pulse(j.channel)?;
        let shown = if p == 0 {
            "-".to_string()
        } else {
            p.to_string()
        };
        println!(
            "{:<14} {:>7} {:>8} {:>6} {:>6} {:>6}",
            j.name, j.channel, shown, j.min_us, j.home_us, j.max_us
        );
    }
    Ok(())
}
