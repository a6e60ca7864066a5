//! Rate limit for repeated warnings about bad input (garbage written into the button
//! FIFO must not flood the log or cost the control loop a formatted line per byte).

use std::time::Duration;

/// At most one warning about bad input per this long; the rest are counted and the
/// count is reported with the next warning.
pub const WARN_EVERY: Duration = Duration::from_secs(10);

/// Rate limit for repeated warnings (garbage written into the FIFO).
#[derive(Debug, Default)]
pub struct Throttle {
    last: Option<Duration>,
    suppressed: u64,
}

impl Throttle {
    /// `Some(n)` when a warning may be logged now (`n` earlier ones were suppressed);
    /// `None` when it is to be counted only.
    pub fn allow(&mut self, now: Duration) -> Option<u64> {
        match self.last {
            Some(t) if now.saturating_sub(t) < WARN_EVERY => {
                self.suppressed += 1;
                None
            }
            _ => {
                self.last = Some(now);
                Some(std::mem::take(&mut self.suppressed))
            }
        }
    }
}

pub(crate) fn suppressed_note(n: u64) -> String {
    if n == 0 {
        String::new()
    } else {
        format!(" ({n} similar warnings suppressed)")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_warning_per_period_then_the_count() {
        let mut t = Throttle::default();
        let s = Duration::from_secs;
        assert_eq!(t.allow(s(0)), Some(0));
        for k in 1..=5 {
            assert_eq!(t.allow(s(k)), None, "within {WARN_EVERY:?}");
        }
        assert_eq!(
            t.allow(s(10)),
            Some(5),
            "the next one reports the 5 suppressed"
        );
        assert_eq!(t.allow(s(11)), None);
        assert_eq!(suppressed_note(0), "");
        assert_eq!(suppressed_note(3), " (3 similar warnings suppressed)");
    }
}
