//! The safety stage: the last word before a pulse reaches the SSC-32U.
//!
//! # Operator's manual
//! Every tick, for each joint (board order, as in `[[arm.joints]]`):
//! 1. a desired pulse that is NaN or ±∞ (a broken model output) holds the last commanded one;
//! 2. it is clamped to the joint's `min_us..=max_us`;
//! 3. its change from the last commanded pulse is limited to `arm.max_speed_us_per_s` × the
//!    tick's period (to the nearest µs, at least 1, at most a servo's whole range): 900 µs in
//!    a model's 250 ms tick at 3600 µs/s, 120 µs in a 30 Hz teleoperation tick.
//!
//! So a joint never leaves its calibrated range and never moves faster than
//! `max_speed_us_per_s`, whatever the model says and whatever its rate: the network runs
//! the arm at the speed its demonstrations were taught at. Calibrate the limits with
//! `armpilot servo jog` first: the stage trusts them.
//!
//! # For maintainers
//! [`SafetyStage::apply`] is allocation-free and cannot panic; the returned [`SafetyReport`]
//! counts what it had to correct, for the loop's log line.

use super::{ArmConfig, MAX_ARM_JOINTS, MAX_STEP_US, ServoError};
use std::time::Duration;

/// What the stage had to correct in one tick (counts of joints).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SafetyReport {
    /// NaN or ±∞: held the last pulse.
    pub non_finite: u8,
    /// Outside `min_us..=max_us`: clamped.
    pub clamped: u8,
    /// Change faster than `max_speed_us_per_s`: limited.
    pub rate_limited: u8,
}

impl SafetyReport {
    /// True if the stage corrected any joint.
    pub fn any(&self) -> bool {
        self.non_finite + self.clamped + self.rate_limited > 0
    }
}

/// Limits of every joint, copied from the [`ArmConfig`].
#[derive(Debug, Clone)]
pub struct SafetyStage {
    joints: usize,
    min: [u16; MAX_ARM_JOINTS],
    max: [u16; MAX_ARM_JOINTS],
    speed: u16,
}

impl SafetyStage {
    /// Fails (`Invalid`) on a config that [`ArmConfig::validate`] would reject.
    pub fn new(cfg: &ArmConfig) -> Result<SafetyStage, ServoError> {
        cfg.validate().map_err(|e| ServoError::Invalid {
            op: "arm config",
            what: format!("{}: expected {}", e.field, e.expected),
        })?;
        let mut s = SafetyStage {
            joints: cfg.joints.len(),
            min: [0; MAX_ARM_JOINTS],
            max: [0; MAX_ARM_JOINTS],
            speed: cfg.max_speed_us_per_s,
        };
        for (i, j) in cfg.joints.iter().enumerate() {
            s.min[i] = j.min_us;
            s.max[i] = j.max_us;
        }
        Ok(s)
    }

    /// Number of joints.
    pub fn joints(&self) -> usize {
        self.joints
    }

    /// `(min_us, max_us)` of joint `i`.
    pub fn limits(&self, i: usize) -> Option<(u16, u16)> {
        (i < self.joints).then(|| (self.min[i], self.max[i]))
    }

    /// Top speed of a joint, in µs per second (`arm.max_speed_us_per_s`).
    pub fn max_speed_us_per_s(&self) -> u16 {
        self.speed
    }

    /// Largest change of a joint's pulse in a tick of `period`, in µs: the top speed ×
    /// `period` to the nearest µs, at least 1 (a joint can always move), at most
    /// [`MAX_STEP_US`].
    pub fn max_step_us(&self, period: Duration) -> u16 {
        let us = period.as_micros().min(10_000_000) as u64; // ≥ 10 s: the cap holds anyway
        let step = (u64::from(self.speed) * us + 500_000) / 1_000_000;
        step.clamp(1, u64::from(MAX_STEP_US)) as u16
    }

    /// Compute this tick's pulses into `out` from `desired` and `last` (all of length
    /// [`joints`](Self::joints)), the tick lasting `period`. `last` outside a joint's
    /// limits is first brought inside them.
    pub fn apply(
        &self,
        desired: &[f32],
        last: &[u16],
        out: &mut [u16],
        period: Duration,
    ) -> Result<SafetyReport, ServoError> {
        let n = self.joints;
        if desired.len() != n || last.len() != n || out.len() != n {
            return Err(ServoError::Invalid {
                op: "safety stage",
                what: format!(
                    "expected {n} joints, got desired {} / last {} / out {}",
                    desired.len(),
                    last.len(),
                    out.len()
                ),
            });
        }
        let mut report = SafetyReport::default();
        let step = f32::from(self.max_step_us(period));
        for i in 0..n {
            let (lo, hi) = (f32::from(self.min[i]), f32::from(self.max[i]));
            let prev = f32::from(last[i]).clamp(lo, hi);
            let d = desired[i];
            let target = if !d.is_finite() {
                report.non_finite += 1;
                prev
            } else if d < lo || d > hi {
                report.clamped += 1;
                d.clamp(lo, hi)
            } else {
                d
            };
            let delta = target - prev;
            let limited = if delta.abs() > step {
                report.rate_limited += 1;
                prev + step.copysign(delta)
            } else {
                target
            };
            // `limited` is finite and inside [lo, hi], which are integers, so rounding stays
            // inside too; the cast cannot saturate.
            out[i] = limited.round().clamp(lo, hi) as u16;
        }
        Ok(report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::servo::JointConfig;

    fn cfg() -> ArmConfig {
        let j = |name: &str, channel| JointConfig {
            name: name.into(),
            channel,
            min_us: 600,
            centre_us: 1500,
            max_us: 2400,
            home_us: 1500,
        };
        ArmConfig {
            max_speed_us_per_s: 400,
            home_speed_us_per_s: 300,
            release_on_shutdown: false,
            joints: vec![j("a", 0), j("b", 1), j("c", 2)],
        }
    }

    const TICK: Duration = Duration::from_millis(250);

    #[test]
    fn nan_holds_clamp_and_step_limit() {
        let s = SafetyStage::new(&cfg()).unwrap();
        let mut out = [0u16; 3];
        let r = s
            .apply(
                &[f32::NAN, 5000.0, 1450.4],
                &[1500, 2350, 1500],
                &mut out,
                TICK,
            )
            .unwrap();
        assert_eq!(out, [1500, 2400, 1450]);
        assert_eq!(
            r,
            SafetyReport {
                non_finite: 1,
                clamped: 1,
                rate_limited: 0
            }
        );
        let r = s
            .apply(
                &[f32::NEG_INFINITY, -1e30, 1800.0],
                &[1500, 1500, 1500],
                &mut out,
                TICK,
            )
            .unwrap();
        // 400 µs/s × 250 ms = 100 µs
        assert_eq!(out, [1500, 1400, 1600]);
        assert_eq!(
            r,
            SafetyReport {
                non_finite: 1,
                clamped: 1,
                rate_limited: 2
            }
        );
    }

    #[test]
    fn wrong_lengths_are_an_error_not_a_panic() {
        let s = SafetyStage::new(&cfg()).unwrap();
        let mut out = [0u16; 3];
        assert!(s.apply(&[1500.0; 2], &[1500; 3], &mut out, TICK).is_err());
        assert!(
            s.apply(&[1500.0; 3], &[1500; 3], &mut out[..1], TICK)
                .is_err()
        );
    }

    #[test]
    fn the_step_is_the_speed_times_the_period() {
        let s = SafetyStage::new(&cfg()).unwrap();
        let ms = Duration::from_millis;
        assert_eq!(s.max_step_us(ms(250)), 100);
        assert_eq!(s.max_step_us(Duration::from_secs_f64(1.0 / 30.0)), 13); // 13.33
        assert_eq!(s.max_step_us(ms(1)), 1); // 0.4 µs: a joint can still move
        assert_eq!(s.max_step_us(Duration::ZERO), 1);
        assert_eq!(s.max_step_us(ms(60_000)), MAX_STEP_US);
        assert_eq!(s.max_step_us(Duration::MAX), MAX_STEP_US);
        // the same speed at two rates: four 30 Hz-ish ticks of 62.5 ms go as far as one of 250
        let mut out = [0u16; 3];
        let mut last = [1500u16; 3];
        for _ in 0..4 {
            s.apply(&[2000.0; 3], &last, &mut out, Duration::from_micros(62_500))
                .unwrap();
            last = out;
        }
        let mut one = [0u16; 3];
        s.apply(&[2000.0; 3], &[1500; 3], &mut one, ms(250))
            .unwrap();
        assert_eq!(last, one);
        assert_eq!(one, [1600; 3]);
    }

    #[test]
    fn bad_config_is_refused() {
        let mut c = cfg();
        c.joints[0].min_us = 3000;
        assert!(SafetyStage::new(&c).is_err());
    }
}
