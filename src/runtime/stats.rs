//! Per-stage timing in fixed ring buffers, and the counters a roboticist watches.
//! Recording is a store into an array; percentiles are computed only for the summary.

use std::time::Duration;

/// Samples kept per stage (at 30 Hz: ~34 s).
pub const RING: usize = 1024;

/// The stages of a tick, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// `Camera::latest`: fetching the newest frame.
    Frame = 0,
    /// The frame → normalised CHW network input.
    Preprocess,
    /// The image encoder network (`Policy::encode`).
    Encoder,
    /// The controller network predicting every joint (`Policy::decide`).
    Controller,
    /// Sending the joint command to the arm (safety stage included).
    Servo,
    /// The whole tick, end to end.
    Tick,
}

/// Every stage, in tick order (the index of each is `stage as usize`).
pub const STAGES: [Stage; 6] = [
    Stage::Frame,
    Stage::Preprocess,
    Stage::Encoder,
    Stage::Controller,
    Stage::Servo,
    Stage::Tick,
];

impl Stage {
    /// The stage's name in the summary line ("frame", "preprocess", ...).
    pub fn name(self) -> &'static str {
        [
            "frame",
            "preprocess",
            "encoder",
            "controller",
            "servo",
            "tick",
        ][self as usize]
    }
}

/// The last [`RING`] durations of one stage, in µs (older samples overwritten).
#[derive(Clone)]
pub struct Ring {
    samples: [u32; RING], // microseconds
    len: usize,
    next: usize,
}

impl Default for Ring {
    fn default() -> Self {
        Ring {
            samples: [0; RING],
            len: 0,
            next: 0,
        }
    }
}

impl Ring {
    /// Record one duration (stored in µs, saturating at `u32::MAX`).
    pub fn push(&mut self, d: Duration) {
        self.samples[self.next] = d.as_micros().min(u128::from(u32::MAX)) as u32;
        self.next = (self.next + 1) % RING;
        self.len = (self.len + 1).min(RING);
    }
    /// How many samples the ring holds (at most [`RING`]).
    pub fn len(&self) -> usize {
        self.len
    }
    /// Whether nothing has been recorded yet.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// (p50, p99) in µs of what the ring holds; `scratch` avoids an allocation.
    pub fn percentiles(&self, scratch: &mut [u32; RING]) -> (u32, u32) {
        if self.len == 0 {
            return (0, 0);
        }
        let s = &mut scratch[..self.len];
        s.copy_from_slice(&self.samples[..self.len]);
        s.sort_unstable();
        let at = |q: f64| s[((self.len - 1) as f64 * q).round() as usize];
        (at(0.5), at(0.99))
    }
}

/// Counters since start.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Ticks run.
    pub ticks: u64,
    /// Ticks that sent a model command.
    pub commands: u64,
    /// Running ticks with no fresh frame (none new, or older than the max age): held.
    pub stale: u64,
    /// Ticks that ran past their period (the next one starts on the schedule, not late).
    pub overruns: u64,
    /// Periods skipped because a tick (or homing) overran.
    pub skipped: u64,
    /// Ticks whose camera read or preprocessing failed.
    pub camera_errors: u64,
    /// Model faults (encoder or controller failed): each stops the task.
    pub model_faults: u64,
    /// Servo link losses.
    pub link_faults: u64,
    /// Joint commands the safety stage changed (clamped, rate-limited or non-finite).
    pub safety_corrections: u64,
    /// Bundles swapped in by a live reload.
    pub reloads: u64,
    /// Live reloads that failed (the old bundle kept running).
    pub reload_failures: u64,
    /// Task presses beyond the model's task count (ignored; the first is logged).
    pub unknown_task_presses: u64,
}

/// Per-stage timing rings and the counters of one control loop.
#[derive(Clone, Default)]
pub struct Stats {
    /// One ring per [`Stage`], indexed by `stage as usize`.
    pub rings: [Ring; 6],
    /// Counters since start.
    pub counters: Counters,
}

impl Stats {
    /// Record the duration `d` of `stage`.
    pub fn record(&mut self, stage: Stage, d: Duration) {
        self.rings[stage as usize].push(d);
    }

    /// The one-line summary (built only when it is logged, every `stats_interval_s`).
    pub fn summary(&self, scratch: &mut [u32; RING]) -> String {
        let mut s = String::with_capacity(SUMMARY_CAPACITY);
        self.summary_into(scratch, &mut s);
        s
    }

    /// The summary written into `out`, which the loop preallocates
    /// ([`SUMMARY_CAPACITY`]): the periodic log line costs no allocation.
    pub fn summary_into(&self, scratch: &mut [u32; RING], out: &mut String) {
        use std::fmt::Write;
        out.clear();
        for st in STAGES {
            let (p50, p99) = self.rings[st as usize].percentiles(scratch);
            let _ = write!(
                out,
                "{} {:.2}/{:.2} ",
                st.name(),
                p50 as f64 / 1e3,
                p99 as f64 / 1e3
            );
        }
        let c = &self.counters;
        let _ = write!(
            out,
            "ms (p50/p99) | ticks {} commands {} stale {} overruns {} skipped {} camera_errors {} model_faults {} link_faults {} safety {}",
            c.ticks,
            c.commands,
            c.stale,
            c.overruns,
            c.skipped,
            c.camera_errors,
            c.model_faults,
            c.link_faults,
            c.safety_corrections
        );
    }
}

/// Bytes reserved for the summary line (it is ~300).
pub const SUMMARY_CAPACITY: usize = 1024;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_percentiles_and_wraparound() {
        let mut r = Ring::default();
        let mut scratch = [0; RING];
        assert_eq!(r.percentiles(&mut scratch), (0, 0));
        for i in 1..=100u64 {
            r.push(Duration::from_micros(i));
        }
        assert_eq!(r.percentiles(&mut scratch), (51, 99));
        for _ in 0..RING {
            r.push(Duration::from_micros(7));
        }
        assert_eq!(r.len(), RING);
        assert_eq!(r.percentiles(&mut scratch), (7, 7));
    }
}
