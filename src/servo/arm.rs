//! The arm as the control loop sees it: joints in board order, a handshake, slow homing,
//! one safe group move per tick, and recovery after a lost link.
//!
//! # Operator's manual
//! - At start-up armpilot asks the board `VER` (no answer: wrong baud rate or wrong port),
//!   reads where each servo is (`QP`), and moves all joints to `home_us` at
//!   `arm.home_speed_us_per_s`. A servo that had no pulse yet (board just powered) jumps to
//!   home at full speed: that is the SSC-32U's behaviour, so park the arm near home before
//!   powering VS.
//! - Each tick the model's pulses pass the safety stage (see [`super::safety`]) and go out
//!   as one group move whose `T` is the tick period, so the servos glide from tick to tick.
//! - If the USB link drops, commands are refused (`LinkDown`) until the board is back; then
//!   armpilot reconnects every `serial.reconnect_interval_ms`, handshakes and homes slowly
//!   again before the model gets the arm back.
//! - At shutdown the arm homes; it goes limp only with `arm.release_on_shutdown = true`.
//!
//! # For maintainers
//! [`Arm::command`] does no allocation on its success path. Every wait is a `clock.sleep`
//! between `Q` polls, with a deadline from the distance, the home speed and a margin, so
//! the simulator's stepped clock runs homing instantly.

use super::safety::{SafetyReport, SafetyStage};
use super::{
    ArmConfig, JointConfig, MAX_ARM_JOINTS, MoveStatus, ServoBus, ServoError, ServoTarget,
};
use crate::clock::Clock;
use std::time::Duration;

/// Time between two `Q` polls while waiting for a slow move.
pub const POLL_INTERVAL: Duration = Duration::from_millis(20);

/// A group move's `T` for a tick of `period`: whole ms, 1..=65535.
fn period_ms(period: Duration) -> u16 {
    period.as_millis().clamp(1, u128::from(u16::MAX)) as u16
}

/// Where the arm stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmState {
    /// No handshake yet.
    Disconnected,
    /// Handshake done and pulses read, not homed (or released): jog, home, release allowed.
    Connected,
    /// Homed: [`Arm::command`] is obeyed.
    Ready,
    /// The link failed: [`Arm::try_recover`] until it returns `true`.
    LinkDown,
}

/// The AL5D on a [`ServoBus`]: joints in board order, behind the safety stage.
pub struct Arm<B: ServoBus> {
    bus: B,
    cfg: ArmConfig,
    safety: SafetyStage,
    n: usize,
    /// Last pulse sent (or read back) per joint; 0 = the board outputs none.
    last: [u16; MAX_ARM_JOINTS],
    state: ArmState,
    version: heapless::String<64>,
    reconnect_interval: Duration,
    last_attempt: Option<Duration>,
    report: SafetyReport,
}

impl<B: ServoBus> Arm<B> {
    /// Fails (`Invalid`) on a config that `ArmConfig::validate` rejects. Talks to nothing yet.
    pub fn new(bus: B, cfg: ArmConfig) -> Result<Arm<B>, ServoError> {
        let safety = SafetyStage::new(&cfg)?;
        let n = cfg.joints.len();
        Ok(Arm {
            bus,
            cfg,
            safety,
            n,
            last: [0; MAX_ARM_JOINTS],
            state: ArmState::Disconnected,
            version: heapless::String::new(),
            reconnect_interval: Duration::from_secs(1),
            last_attempt: None,
            report: SafetyReport::default(),
        })
    }

    /// Wait at least this long between reconnect attempts (`serial.reconnect_interval_ms`).
    pub fn set_reconnect_interval(&mut self, d: Duration) {
        self.reconnect_interval = d;
    }

    /// Handshake and read the current pulses (no movement). Enough for jog/release/home.
    pub fn connect(&mut self) -> Result<(), ServoError> {
        let v = match self.bus.version() {
            // One retry: a partial line left in the board's buffer swallows the first VER.
            Err(ServoError::Timeout { .. }) => self.bus.version(),
            other => other,
        }
        .map_err(|e| self.fail(e))?;
        if !v.get(..5).is_some_and(|p| p.eq_ignore_ascii_case("SSC32")) {
            return Err(ServoError::Handshake {
                port: self.bus.name().to_string(),
                answer: v.as_str().to_string(),
            });
        }
        self.version = v;
        for i in 0..self.n {
            let p = self
                .bus
                .query_pulse(self.cfg.joints[i].channel)
                .map_err(|e| self.fail(e))?;
            self.last[i] = p;
        }
        self.state = ArmState::Connected;
        Ok(())
    }

    /// [`connect`](Self::connect), then [`home`](Self::home): the arm is then [`ArmState::Ready`].
    pub fn start(&mut self, clock: &dyn Clock) -> Result<(), ServoError> {
        self.connect()?;
        self.home(clock)
    }

    /// Move every joint to `home_us` at the home speed and wait until it has arrived.
    pub fn home(&mut self, clock: &dyn Clock) -> Result<(), ServoError> {
        self.require_link("home")?;
        let mut to = [0u16; MAX_ARM_JOINTS];
        for (t, j) in to.iter_mut().zip(&self.cfg.joints) {
            *t = j.home_us;
        }
        if let Err(e) = self.move_slowly(&to[..self.n], None, clock, "home") {
            // Not home (a stalled servo, a lost link): commands wait for a good home.
            if self.state == ArmState::Ready {
                self.state = ArmState::Connected;
            }
            return Err(e);
        }
        self.state = ArmState::Ready;
        Ok(())
    }

    /// One control tick of `period`: `desired_us` (board order, any f32) through the safety
    /// stage (at most `arm.max_speed_us_per_s` × `period` a joint), then one group move
    /// arriving after `period` (its `T`, in whole ms, at least 1).
    pub fn command(&mut self, desired_us: &[f32], period: Duration) -> Result<(), ServoError> {
        match self.state {
            ArmState::Ready => {}
            ArmState::LinkDown => {
                return Err(ServoError::LinkDown {
                    port: self.bus.name().to_string(),
                });
            }
            _ => {
                return Err(ServoError::NotStarted {
                    port: self.bus.name().to_string(),
                    op: "command",
                });
            }
        }
        let mut out = [0u16; MAX_ARM_JOINTS];
        self.report =
            self.safety
                .apply(desired_us, &self.last[..self.n], &mut out[..self.n], period)?;
        let mut targets = [ServoTarget {
            channel: 0,
            pulse_us: 0,
            speed_us_per_s: None,
        }; MAX_ARM_JOINTS];
        for i in 0..self.n {
            targets[i] = ServoTarget {
                channel: self.cfg.joints[i].channel,
                pulse_us: out[i],
                speed_us_per_s: None,
            };
        }
        self.bus
            .group_move(&targets[..self.n], Some(period_ms(period)))
            .map_err(|e| self.fail(e))?;
        self.last[..self.n].copy_from_slice(&out[..self.n]);
        Ok(())
    }

    /// Stop sending pulses to every joint (the arm goes limp and falls). Home before the
    /// next [`command`](Self::command).
    pub fn release(&mut self) -> Result<(), ServoError> {
        self.require_link("release")?;
        for i in 0..self.n {
            self.bus
                .release(self.cfg.joints[i].channel)
                .map_err(|e| self.fail(e))?;
            self.last[i] = 0;
        }
        self.state = ArmState::Connected;
        Ok(())
    }

    /// Home, then release if `arm.release_on_shutdown`.
    pub fn shutdown(&mut self, clock: &dyn Clock) -> Result<(), ServoError> {
        self.home(clock)?;
        if self.cfg.release_on_shutdown {
            self.release()?;
        }
        Ok(())
    }

    /// Bring a not-ready arm back to [`ArmState::Ready`], at most one attempt per reconnect
    /// interval: after a link failure (or a failed start) reconnect, handshake and home; when
    /// connected but not homed (released), home. `Ok(true)`: the arm obeys commands (again);
    /// `Ok(false)`: the link is not back yet, call again later. `Err`: the board answered,
    /// but wrongly (another device on the port, a stalled home move).
    pub fn try_recover(&mut self, clock: &dyn Clock) -> Result<bool, ServoError> {
        if self.state == ArmState::Ready {
            return Ok(true);
        }
        let now = clock.now();
        if self
            .last_attempt
            .is_some_and(|t| now < t + self.reconnect_interval)
        {
            return Ok(false);
        }
        self.last_attempt = Some(now);
        let before = self.state;
        let result = match before {
            ArmState::Connected => self.home(clock),
            _ => self
                .bus
                .reconnect()
                .and_then(|()| self.connect())
                .and_then(|()| self.home(clock)),
        };
        match result {
            Ok(()) => {
                log::info!("servo bus {}: arm connected and homed", self.bus.name());
                Ok(true)
            }
            Err(e) => {
                self.last_attempt = Some(now);
                if before == ArmState::LinkDown {
                    self.state = ArmState::LinkDown;
                }
                if e.is_link_failure() {
                    log::debug!("servo bus {}: not back yet: {e}", self.bus.name());
                    Ok(false)
                } else {
                    Err(e)
                }
            }
        }
    }

    /// Bring-up: move joint `joint` (board order) to `pulse_us`, clamped to its limits, at
    /// the home speed, and wait. Returns the pulse actually commanded.
    pub fn jog(
        &mut self,
        joint: usize,
        pulse_us: u16,
        clock: &dyn Clock,
    ) -> Result<u16, ServoError> {
        self.require_link("jog")?;
        let Some((lo, hi)) = self.safety.limits(joint) else {
            return Err(ServoError::UnknownJoint {
                joint: format!("#{joint}"),
            });
        };
        let p = pulse_us.clamp(lo, hi);
        let mut to = [0u16; MAX_ARM_JOINTS];
        to[..self.n].copy_from_slice(&self.last[..self.n]);
        to[joint] = p;
        self.move_slowly(&to[..self.n], Some(joint), clock, "jog")?;
        Ok(p)
    }

    /// Board-order index of the joint named `name`.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.cfg.joint_index(name)
    }
    /// The joints, board order.
    pub fn joints(&self) -> &[JointConfig] {
        &self.cfg.joints
    }
    /// The `[arm]` config the arm was built with.
    pub fn config(&self) -> &ArmConfig {
        &self.cfg
    }
    /// The pulses last sent (0: none, e.g. released), board order.
    pub fn last_commanded(&self) -> &[u16] {
        &self.last[..self.n]
    }
    /// What the safety stage corrected in the last [`command`](Self::command).
    pub fn last_safety_report(&self) -> SafetyReport {
        self.report
    }
    /// Where the arm stands now.
    pub fn state(&self) -> ArmState {
        self.state
    }
    /// True when the arm is [`ArmState::Ready`] (homed, obeys [`command`](Self::command)).
    pub fn is_ready(&self) -> bool {
        self.state == ArmState::Ready
    }
    /// The `VER` answer of the last handshake.
    pub fn firmware_version(&self) -> &str {
        &self.version
    }
    /// The servo bus.
    pub fn bus(&self) -> &B {
        &self.bus
    }
    /// The servo bus, mutably.
    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }

    fn require_link(&self, op: &'static str) -> Result<(), ServoError> {
        match self.state {
            ArmState::Connected | ArmState::Ready => Ok(()),
            ArmState::LinkDown => Err(ServoError::LinkDown {
                port: self.bus.name().to_string(),
            }),
            ArmState::Disconnected => Err(ServoError::NotStarted {
                port: self.bus.name().to_string(),
                op,
            }),
        }
    }

    /// Mark the link down on a link failure (once connected); pass the error on.
    fn fail(&mut self, e: ServoError) -> ServoError {
        if e.is_link_failure() && self.state != ArmState::Disconnected {
            if self.state != ArmState::LinkDown {
                self.last_attempt = None;
                log::warn!("{e}; commands are refused until the link is back and the arm re-homed");
            }
            self.state = ArmState::LinkDown;
        }
        e
    }

    /// Group move to `to` (board order; only joint `only` if given) at the home speed, then
    /// poll `Q` until done or past a deadline from the longest distance.
    fn move_slowly(
        &mut self,
        to: &[u16],
        only: Option<usize>,
        clock: &dyn Clock,
        op: &'static str,
    ) -> Result<(), ServoError> {
        let speed = self.cfg.home_speed_us_per_s;
        let mut targets = [ServoTarget {
            channel: 0,
            pulse_us: 0,
            speed_us_per_s: None,
        }; MAX_ARM_JOINTS];
        let (mut k, mut dist) = (0, 0u16);
        for i in (0..self.n).filter(|i| only.is_none_or(|j| j == *i)) {
            targets[k] = ServoTarget {
                channel: self.cfg.joints[i].channel,
                pulse_us: to[i],
                speed_us_per_s: Some(speed),
            };
            if self.last[i] != 0 {
                dist = dist.max(self.last[i].abs_diff(to[i]));
            }
            k += 1;
        }
        self.bus
            .group_move(&targets[..k], None)
            .map_err(|e| self.fail(e))?;
        for i in (0..self.n).filter(|i| only.is_none_or(|j| j == *i)) {
            self.last[i] = to[i];
        }
        let travel = Duration::from_secs_f64(f64::from(dist) / f64::from(speed.max(1)));
        let waited_max = travel + travel / 2 + Duration::from_secs(1);
        let start = clock.now();
        loop {
            match self.bus.move_status().map_err(|e| self.fail(e))? {
                MoveStatus::Done => return Ok(()),
                MoveStatus::Moving => {}
            }
            let waited = clock.now().saturating_sub(start);
            if waited >= waited_max {
                return Err(ServoError::MoveTimeout {
                    port: self.bus.name().to_string(),
                    op,
                    waited,
                });
            }
            clock.sleep(POLL_INTERVAL);
        }
    }
}
