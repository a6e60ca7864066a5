//! Time for the control loop: the real monotonic clock on the robot, and a stepped clock
//! that tests and the simulator advance instantly, so a whole run goes faster than real time.
//!
//! Both are cheap to clone and share one timeline between the loop and the simulated
//! devices (the SSC-32U emulator interpolates servo moves on it, the simulated camera
//! stamps its frames with it).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// A monotonic timeline starting at zero when the clock was made.
pub trait Clock: Send + Sync {
    /// Time since the clock's zero.
    fn now(&self) -> Duration;
    /// Block until `deadline` (returns at once if it has passed).
    fn sleep_until(&self, deadline: Duration);
    /// Block for `d`.
    fn sleep(&self, d: Duration) {
        self.sleep_until(self.now() + d);
    }
}

/// `CLOCK_MONOTONIC` (through `Instant`), with real sleeps.
#[derive(Clone, Debug)]
pub struct MonotonicClock {
    origin: Instant,
}

impl MonotonicClock {
    /// A clock whose zero is now.
    pub fn new() -> Self {
        MonotonicClock {
            origin: Instant::now(),
        }
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    fn now(&self) -> Duration {
        self.origin.elapsed()
    }
    fn sleep_until(&self, deadline: Duration) {
        let now = self.now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        }
    }
}

/// Simulated time: `sleep_until` jumps the shared timeline forward instead of waiting.
#[derive(Clone, Debug, Default)]
pub struct SteppedClock {
    nanos: Arc<AtomicU64>,
}

impl SteppedClock {
    /// A clock at zero (clones share its timeline).
    pub fn new() -> Self {
        Self::default()
    }
    /// Move time forward by `d` (e.g. to model the time a tick's work took).
    pub fn advance(&self, d: Duration) {
        self.nanos.fetch_add(d.as_nanos() as u64, Ordering::SeqCst);
    }
}

impl Clock for SteppedClock {
    fn now(&self) -> Duration {
        Duration::from_nanos(self.nanos.load(Ordering::SeqCst))
    }
    fn sleep_until(&self, deadline: Duration) {
        let target = deadline.as_nanos() as u64;
        self.nanos.fetch_max(target, Ordering::SeqCst);
    }
}

impl<C: Clock + ?Sized> Clock for Arc<C> {
    fn now(&self) -> Duration {
        (**self).now()
    }
    fn sleep_until(&self, deadline: Duration) {
        (**self).sleep_until(deadline)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stepped_clock_jumps_and_never_goes_back() {
        let c = SteppedClock::new();
        let shared = c.clone();
        c.sleep_until(Duration::from_millis(250));
        assert_eq!(shared.now(), Duration::from_millis(250));
        c.sleep_until(Duration::from_millis(100));
        assert_eq!(c.now(), Duration::from_millis(250));
        c.advance(Duration::from_millis(5));
        assert_eq!(shared.now(), Duration::from_millis(255));
        c.sleep(Duration::from_secs(1));
        assert_eq!(c.now(), Duration::from_millis(1255));
    }

    #[test]
    fn monotonic_clock_sleeps_at_least_until_deadline() {
        let c = MonotonicClock::new();
        let d = c.now() + Duration::from_millis(20);
        c.sleep_until(d);
        assert!(c.now() >= d);
    }
}
