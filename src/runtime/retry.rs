//! Starting a task again when the arm has stopped getting anywhere
//! (`control.retry_when_still_s`, off by default).
//!
//! A policy trained from demonstrations has never seen the states its own mistakes leave
//! the arm in, and from some of them it does not move on: the plate pushed part way, a
//! grasp closed beside the object, the arm hovering for the rest of the minute. A
//! demonstration's start it has seen hundreds of times. So when no joint's commanded pulse
//! has moved more than `control.still_us` for `control.retry_when_still_s` seconds, the loop
//! takes the arm back to its home pose (each tick one safety-limited step, at the top speed
//! the policy has too), then restarts the task in the policy (its memory and latched values
//! cleared, as a button press would) and hands it the arm again; the task's time limit runs
//! on. Nothing here allocates; the one log line is an event, like a task change.

use crate::servo::MAX_ARM_JOINTS;
use std::time::Duration;

/// Where the arm stood when it last moved, and whether it is on its way home to retry.
#[derive(Debug, Clone)]
pub(super) struct StillWatch {
    after: Option<Duration>,
    still_us: u16,
    anchor: [u16; MAX_ARM_JOINTS],
    since: Duration,
    returning: bool,
    /// Retries since the task started.
    pub(super) retries: u32,
    /// experiment (ARMPILOT_RETRY_IN_PLACE=1): clear the memory, keep the arm.
    pub(super) in_place: bool,
}

impl StillWatch {
    /// Off when `after` is `None`.
    pub(super) fn new(after: Option<Duration>, still_us: u16) -> StillWatch {
        StillWatch {
            after,
            still_us,
            anchor: [0; MAX_ARM_JOINTS],
            since: Duration::ZERO,
            returning: false,
            retries: 0,
            in_place: std::env::var_os("ARMPILOT_RETRY_IN_PLACE").is_some(),
        }
    }

    /// A task starts (a press) from `pose` at `now`.
    pub(super) fn start(&mut self, pose: &[u16], now: Duration) {
        self.resume(pose, now);
        self.retries = 0;
    }

    /// The policy has the arm again (after a start or a return), from `pose` at `now`.
    pub(super) fn resume(&mut self, pose: &[u16], now: Duration) {
        let n = pose.len().min(MAX_ARM_JOINTS);
        self.anchor[..n].copy_from_slice(&pose[..n]);
        self.since = now;
        self.returning = false;
    }

    /// Whether the arm is on its way home before a retry.
    pub(super) fn returning(&self) -> bool {
        self.returning
    }

    /// After the policy's command: the arm now at `pose`. True when it has stayed within
    /// `still_us` of where it stood for `after`: it is now on its way home.
    pub(super) fn commanded(&mut self, pose: &[u16], now: Duration) -> bool {
        let Some(after) = self.after else {
            return false;
        };
        let moved = pose
            .iter()
            .zip(&self.anchor)
            .any(|(p, a)| p.abs_diff(*a) > self.still_us);
        if moved {
            self.resume(pose, now);
            return false;
        }
        if now.saturating_sub(self.since) >= after {
            self.returning = true;
            self.retries += 1;
            return true;
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(x: f32) -> Duration {
        Duration::from_secs_f32(x)
    }

    #[test]
    fn still_for_the_whole_time_turns_back_and_a_move_restarts_the_count() {
        let mut w = StillWatch::new(Some(s(3.0)), 20);
        w.start(&[1500, 1500], s(0.0));
        assert!(!w.commanded(&[1510, 1490], s(2.0)), "within 20 us, 2 s");
        assert!(
            !w.commanded(&[1530, 1500], s(2.5)),
            "moved 30 us: counted from here"
        );
        assert!(!w.commanded(&[1530, 1510], s(5.4)));
        assert!(
            w.commanded(&[1540, 1510], s(5.5)),
            "3 s within 20 us of 1530, 1500"
        );
        assert!(w.returning() && w.retries == 1);
        w.resume(&[1500, 1500], s(7.0));
        assert!(!w.returning());
        assert!(!w.commanded(&[1500, 1500], s(9.9)) && w.commanded(&[1500, 1500], s(10.0)));
        assert_eq!(w.retries, 2);
        w.start(&[1500, 1500], s(20.0));
        assert_eq!(w.retries, 0, "a new task counts again");
    }

    #[test]
    fn off_never_turns_back() {
        let mut w = StillWatch::new(None, 20);
        w.start(&[1500], s(0.0));
        assert!(!w.commanded(&[1500], s(1000.0)) && !w.returning());
    }
}
