//! A trained policy takes the arm from the scripted demonstrator now and then, so a
//! recording shows how to come back from *that policy's* mistakes (DAgger's idea, Ross et
//! al. 2011, in the form of HG-DAgger, Kelly et al. 2019: the learner drives, the teacher
//! takes over and its corrections are the labels).
//!
//! DART's pushes ([`super::Perturbation`]) are random offsets; a policy trained on them
//! still drifts to where *it* goes wrong — the average place of the demonstrations rather
//! than this trial's (docs/results.md). [`Takeover`] runs the bundle through the same
//! preprocessing, encoder, controller and sampler as the runtime, at the bundle's rate, on
//! the simulated camera's frames, from the episode's start to its end, so its LSTM has the
//! whole episode behind it as on the robot (its pose block is the arm's last command,
//! whoever gave it). In bursts of [`BURST_S`] after quiet gaps of [`GAP_S`] its command,
//! held between its ticks, replaces the demonstrator's on the arm joints (the gripper
//! stays the demonstrator's unless asked for — a policy that drops what it carries leaves
//! nothing to show — while in a task whose skill is the squeeze, T4's, the gripper's
//! mistakes are the ones to correct);
//! the safety stage limits it like any command. When a burst ends the demonstrator, which
//! sees the world's ground truth and plans again, brings the arm back. The recorder flags
//! the policy's steps [`crate::dataset::flags::PERTURBED`], so a trainer uses their
//! pictures and poses as inputs and learns the corrections as targets. Bursts, sampling
//! and the policy's RNG are drawn from the episode's seed: a recording stays the same on
//! any machine.
//!
//! [`TakeoverTiming`] sets the gaps and bursts (`record --takeover-gap/--takeover-burst`).
//! [`TakeoverHow::until_close`] (`record --takeover-until-close`) drives differently: the
//! policy has the whole arm, gripper included, from the episode's start until it first
//! closes the fingers from open (its gripper command falls through the grasp's opening),
//! and the demonstrator takes over *before* that close reaches the arm, for the rest of the
//! episode — the correction of where the policy was about to grasp (T1's misses land a
//! centimetre or two beside the wrap, docs/results.md).
//! [`TakeoverHow::until_stuck_s`] (`record --takeover-until-stuck S`) likewise gives the
//! policy the whole arm from the start, until the trial has made no progress for `S`
//! seconds — its furthest milestone ([`crate::sim::task::Task::milestones`], followed by
//! the episode's judge and passed in through [`Takeover::progress`]) unchanged since the
//! start or since the last one it reached — and the demonstrator takes over from there:
//! the way on from where an evaluation's failures sit out the rest of the time limit (the
//! default's T2 and T4 failures reach their furthest in the first ten seconds and stay
//! there for fifty, docs/results.md).
//! The default's short bursts show the way back from the policy's first steps off the
//! demonstrations; longer ones let it drift as far as it does in an evaluation (to the
//! wrong object, or hovering over the goal) before the demonstrator takes the arm back.

use crate::board::BoardConfig;
use crate::camera::FrameBuf;
use crate::eval::EvalError;
use crate::model::manifest::MAX_JOINTS;
use crate::pipeline::{self, Origin, Pipeline, TickError};
use crate::rng::Rng;
use crate::servo::kinematics::ArmModel;
use crate::sim::task::Task;
use crate::sim::world::{GRASP_MM, RELEASE_MM};
use std::path::Path;

/// Quiet time between takeovers, seconds (uniform within).
pub const GAP_S: (f32, f32) = (1.5, 3.5);
/// Length of a takeover, seconds (uniform within).
pub const BURST_S: (f32, f32) = (0.5, 1.5);

/// When the policy takes over: quiet gaps of the demonstrator, then bursts of the policy,
/// each drawn uniformly from its range (seconds; the first gap from the episode's start).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TakeoverTiming {
    /// The demonstrator's time between bursts, `(min, max)` s.
    pub gap_s: (f32, f32),
    /// The policy's time at the arm, `(min, max)` s.
    pub burst_s: (f32, f32),
}

impl Default for TakeoverTiming {
    fn default() -> TakeoverTiming {
        TakeoverTiming {
            gap_s: GAP_S,
            burst_s: BURST_S,
        }
    }
}

/// How a takeover runs: who has the gripper, and when and how long the policy drives.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TakeoverHow {
    /// The bundle drives the gripper too.
    pub gripper: bool,
    /// Its gaps and bursts.
    pub timing: TakeoverTiming,
    /// Instead of the bursts: the policy drives from the start (the gripper too) until it
    /// first closes the fingers from open; the demonstrator has the arm from there.
    pub until_close: bool,
    /// Instead of the bursts: the policy drives from the start (the gripper too) until
    /// the trial's furthest milestone has not changed for this many seconds; the
    /// demonstrator has the arm from there. Within `MIN_STUCK_S..=MAX_SPAN_S`.
    pub until_stuck_s: Option<f32>,
}

/// The shortest `until_stuck_s` [`TakeoverHow::check`] accepts, s.
pub const MIN_STUCK_S: f32 = 0.5;

impl TakeoverHow {
    /// Whether the ways of driving go together and their numbers can be used: the timing
    /// ([`TakeoverTiming::check`]), at most one of `until_close` and `until_stuck_s`, and
    /// `until_stuck_s` finite within `MIN_STUCK_S..=MAX_SPAN_S`. The error names what.
    pub fn check(&self) -> Result<(), String> {
        self.timing.check().map_err(|e| format!("timing {e}"))?;
        match self.until_stuck_s {
            Some(_) if self.until_close => {
                Err("until the first close and until stuck: choose one".into())
            }
            Some(s) if !(MIN_STUCK_S..=MAX_SPAN_S).contains(&s) => Err(format!(
                "until stuck for {s} s: expected {MIN_STUCK_S} to {MAX_SPAN_S} s"
            )),
            _ => Ok(()),
        }
    }
}

/// The longest gap or burst [`TakeoverTiming::check`] accepts, s (the longest task's limit).
pub const MAX_SPAN_S: f32 = 120.0;

impl TakeoverTiming {
    /// Whether both ranges can be drawn from: finite, `min <= max`, gaps within
    /// `0..=MAX_SPAN_S` and bursts within `0.1..=MAX_SPAN_S` s. The error names the range
    /// (`gap` or `burst`) and what was expected.
    pub fn check(&self) -> Result<(), String> {
        for (name, (lo, hi), least) in [("gap", self.gap_s, 0.0), ("burst", self.burst_s, 0.1)] {
            if !(lo.is_finite() && hi.is_finite() && least <= lo && lo <= hi && hi <= MAX_SPAN_S) {
                return Err(format!(
                    "{name} {lo},{hi} s: expected MIN,MAX with {least} <= MIN <= MAX <= {MAX_SPAN_S}"
                ));
            }
        }
        Ok(())
    }
}

/// A bundle policy that takes over a scripted episode in bursts (see the module docs).
#[derive(Debug)]
pub struct Takeover {
    pipe: Pipeline,
    period_s: f32,
    next_tick: f32,
    rng: Rng,
    start: f32,
    end: f32,
    /// The policy's last command, pulses in the board's joint order.
    desired: [f32; MAX_JOINTS],
    /// `desired` holds a command (the policy has ticked at least once).
    ready: bool,
    /// Board index of the gripper when it is not taken over.
    gripper: Option<usize>,
    timing: TakeoverTiming,
    /// `until_close`: the gripper's board index and the arm's calibration (its pulse →
    /// the fingers' opening, against `sim::world::RELEASE_MM` and `GRASP_MM`).
    close: Option<(usize, ArmModel)>,
    /// `until_close`: the policy's gripper command has been open.
    opened: bool,
    /// `until_close` or `until_stuck_s`: handed over, and the driver not yet told
    /// ([`Takeover::handed_over`]).
    handover: bool,
    /// `until_stuck_s`: how long without progress hands over, s.
    stuck_s: Option<f32>,
    /// The furthest milestone [`Takeover::progress`] has seen, and since when, s.
    best: (u8, f32),
    /// The policy drives once, from the start, then hands over (no bursts).
    once: bool,
}

impl Takeover {
    /// The bundle at `dir` made ready for `board` (its golden replay included), running
    /// `task` with its sampler seeded from the trial's `seed`, driving as `how` says (the
    /// gripper too with `how.gripper`; the timing checked: [`TakeoverTiming::check`]).
    pub fn new(
        board: &BoardConfig,
        dir: &Path,
        task: Task,
        seed: u64,
        how: TakeoverHow,
    ) -> Result<Takeover, EvalError> {
        how.check().map_err(EvalError::Takeover)?;
        let TakeoverHow {
            gripper,
            timing,
            until_close,
            until_stuck_s,
        } = how;
        let mut board = board.clone();
        board.control.seed = seed;
        let mut pipe = pipeline::prepare(&board, dir, Origin::CommandLine)?;
        pipe.reset(task.index())?;
        let mut rng = Rng::new(seed ^ 0x7A4E_0FE5_0000_DA66);
        let mut start = uniform(&mut rng, timing.gap_s);
        let mut end = start + uniform(&mut rng, timing.burst_s);
        let g = board.arm.joint_index("gripper");
        let close = match g {
            Some(i) if until_close => {
                (start, end) = (0.0, f32::INFINITY);
                Some((i, ArmModel::new(&board.arm)))
            }
            _ if until_close => {
                return Err(EvalError::Takeover(
                    "until the first close: the board has no joint named \"gripper\" (board.toml [[arm.joints]] name)".into(),
                ));
            }
            _ => None,
        };
        let once = until_close || until_stuck_s.is_some();
        if until_stuck_s.is_some() {
            (start, end) = (0.0, f32::INFINITY);
        }
        Ok(Takeover {
            period_s: pipe.settings().period.as_secs_f32(),
            pipe,
            next_tick: 0.0,
            rng,
            start,
            end,
            desired: [0.0; MAX_JOINTS],
            ready: false,
            gripper: g.filter(|_| !gripper && !once),
            timing,
            close,
            opened: false,
            handover: false,
            stuck_s: until_stuck_s,
            best: (0, 0.0),
            once,
        })
    }

    /// `until_stuck_s`: the trial has reached milestone `reached` at `t` s (the furthest so
    /// far, from the episode's judge); call before [`apply`](Self::apply) with the same
    /// `t`. Only `until_stuck_s` acts on it.
    pub fn progress(&mut self, t: f32, reached: u8) {
        if reached > self.best.0 {
            self.best = (reached, t);
        }
    }

    /// At `t` seconds into the episode, with the camera's newest `frame` and the pulses
    /// last commanded (board order): tick the policy when its tick is due, then overwrite
    /// the arm joints of `desired` (the demonstrator's command, board order) with the
    /// policy's during a takeover. Returns whether it did. Call with increasing `t`.
    pub fn apply(
        &mut self,
        t: f32,
        frame: Option<&FrameBuf>,
        commanded: &[u16],
        desired: &mut [f32],
    ) -> Result<bool, EvalError> {
        if t >= self.next_tick
            && let Some(frame) = frame
        {
            self.tick(frame, commanded)?;
            if let Some((i, model)) = &self.close
                && t < self.end
            {
                let mm = model.opening_mm(self.desired[*i]);
                self.opened |= mm > RELEASE_MM;
                if self.opened && mm < GRASP_MM {
                    // handed over before this close reaches the arm; no burst again
                    (self.start, self.end) = (f32::INFINITY, t);
                    self.handover = true;
                }
            }
            self.next_tick += self.period_s;
            while self.next_tick <= t {
                self.next_tick += self.period_s;
            }
        }
        if let Some(s) = self.stuck_s
            && t < self.end
            && t - self.best.1 >= s
        {
            // handed over where the policy stopped getting anywhere; no burst again
            (self.start, self.end) = (f32::INFINITY, t);
            self.handover = true;
        }
        while t >= self.end && !self.once {
            let from = self.end;
            self.start = from + uniform(&mut self.rng, self.timing.gap_s);
            self.end = self.start + uniform(&mut self.rng, self.timing.burst_s);
        }
        if !self.ready || t < self.start || t >= self.end {
            return Ok(false);
        }
        for (i, d) in desired.iter_mut().enumerate().take(MAX_JOINTS) {
            if Some(i) != self.gripper {
                *d = self.desired[i];
            }
        }
        Ok(true)
    }

    /// `until_close`, `until_stuck_s`: whether the policy handed the arm over in the last [`apply`](Self::apply)
    /// (true once): the demonstrator should take it from where it is.
    pub fn handed_over(&mut self) -> bool {
        std::mem::take(&mut self.handover)
    }

    /// One policy tick, as the runtime's ([`Pipeline::command`]).
    fn tick(&mut self, frame: &FrameBuf, commanded: &[u16]) -> Result<(), EvalError> {
        self.pipe
            .command(frame, commanded, &mut self.desired)
            .map_err(|e| match e {
                TickError::Image(e) => EvalError::Image(e),
                TickError::Policy(e) => EvalError::Policy(e),
            })?;
        self.ready = true;
        Ok(())
    }
}

fn uniform(rng: &mut Rng, (lo, hi): (f32, f32)) -> f32 {
    lo + (hi - lo) * rng.uniform() as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_timing_is_the_documented_one_and_checks() {
        let t = TakeoverTiming::default();
        assert_eq!((t.gap_s, t.burst_s), (GAP_S, BURST_S));
        assert_eq!(t.check(), Ok(()));
        let long = TakeoverTiming {
            gap_s: (0.0, 4.0),
            burst_s: (2.0, MAX_SPAN_S),
        };
        assert_eq!(long.check(), Ok(()));
    }

    #[test]
    fn one_way_of_handing_over_and_a_stuck_time_in_range() {
        let how = |until_close, until_stuck_s| TakeoverHow {
            until_close,
            until_stuck_s,
            ..TakeoverHow::default()
        };
        assert_eq!(how(false, None).check(), Ok(()));
        assert_eq!(how(true, None).check(), Ok(()));
        assert_eq!(how(false, Some(MIN_STUCK_S)).check(), Ok(()));
        assert_eq!(how(false, Some(MAX_SPAN_S)).check(), Ok(()));
        let e = how(true, Some(5.0)).check().unwrap_err();
        assert!(e.contains("choose one"), "{e}");
        for bad in [0.4, -1.0, MAX_SPAN_S + 1.0, f32::NAN, f32::INFINITY] {
            let e = how(false, Some(bad)).check().unwrap_err();
            assert!(
                e.starts_with(&format!("until stuck for {bad} s: expected")),
                "{e}"
            );
        }
        let mut t = how(false, Some(2.0));
        t.timing.burst_s = (0.0, 1.0);
        assert!(t.check().unwrap_err().starts_with("timing burst 0,1"));
    }

    #[test]
    fn a_timing_that_cannot_be_drawn_from_is_refused_naming_the_range() {
        let t = |gap_s, burst_s| TakeoverTiming { gap_s, burst_s };
        let (g, b) = (GAP_S, BURST_S);
        let inf = f32::INFINITY;
        for (t, names) in [
            (t((3.0, 1.0), b), "gap 3,1"),
            (t((-1.0, 1.0), b), "gap -1,1"),
            (t((inf, inf), b), "gap inf,inf"),
            (t(g, (0.0, 1.0)), "burst 0,1"),
            (t(g, (1.0, 500.0)), "burst 1,500"),
            (t(g, (1.0, f32::NAN)), "burst 1,NaN"),
        ] {
            let e = t.check().expect_err(names);
            assert!(
                e.starts_with(names) && e.contains("expected MIN,MAX"),
                "{e}"
            );
        }
    }
}
