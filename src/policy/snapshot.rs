//! [`Snapshot`]: everything that decides the policy's next tick besides the image — the
//! task, the previous joint value, the arm's pose (a `pose` feature block), the sampler's
//! RNG, the LSTM state and the latched latent values. The flight
//! recorder takes one before every acting tick (into a preallocated snapshot: no
//! allocation); `armpilot replay` restores one and runs the tick again.

use super::{Policy, PolicyError};
use crate::model::manifest::MAX_JOINTS;
use crate::rng::Rng;

/// The policy's state before a tick.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    /// The selected task (`None`: idle).
    pub task: Option<usize>,
    /// The previously sampled joint value (the next step's `prev_joint`).
    pub prev: f32,
    /// The `pose` block of the tick's features (model units; zeros without that block).
    pub pose: [f32; MAX_JOINTS],
    /// The sampler.
    pub rng: Rng,
    /// The controller's state tensors, concatenated in the manifest's order; then, for a
    /// bundle with latched latent dimensions, their held values and 1.0 once the task's
    /// first tick took them (0.0 before: all zeros at a task's start, as the LSTM's).
    pub lstm: Vec<f32>,
}

impl Policy {
    /// A snapshot sized for this policy's controller (allocates; once, at set-up).
    pub fn new_snapshot(&self) -> Snapshot {
        let n = self
            .bundle
            .manifest()
            .controller
            .state
            .iter()
            .map(|s| s.size)
            .sum::<usize>()
            + self.latch_len();
        Snapshot {
            task: None,
            prev: 0.0,
            pose: [0.0; MAX_JOINTS],
            rng: Rng::new(0),
            lstm: vec![0.0; n],
        }
    }

    /// Copy the current state into `out` (sized by [`new_snapshot`](Self::new_snapshot)
    /// for this bundle; allocates nothing).
    pub fn snapshot_into(&self, out: &mut Snapshot) -> Result<(), PolicyError> {
        out.task = self.task;
        out.prev = self.prev;
        out.pose = self.pose;
        out.rng = self.rng;
        let mut at = 0;
        for i in 0..self.bundle.manifest().controller.state.len() {
            let s = self.bundle.controller.state(i)?;
            let end = (at + s.len()).min(out.lstm.len());
            out.lstm[at..end].copy_from_slice(&s[..end - at]);
            at = end;
        }
        if self.latch_len() > 0 {
            let end = (at + self.held.len()).min(out.lstm.len());
            out.lstm[at..end].copy_from_slice(&self.held[..end - at]);
            if let Some(t) = out.lstm.get_mut(end) {
                *t = if self.taken { 1.0 } else { 0.0 };
            }
        }
        Ok(())
    }

    /// Values the latch adds to a snapshot's `lstm`: the held values and the taken flag.
    fn latch_len(&self) -> usize {
        if self.latched.is_empty() {
            0
        } else {
            self.latched.len() + 1
        }
    }

    /// Put the policy in the state `s` (replay; allocates inside tract).
    pub fn restore(&mut self, s: &Snapshot) -> Result<(), PolicyError> {
        match s.task {
            Some(t) => self.reset(t)?,
            None => self.clear(),
        }
        self.prev = s.prev;
        self.pose = s.pose;
        self.write_pose();
        self.rng = s.rng;
        let sizes: Vec<usize> = self
            .bundle
            .manifest()
            .controller
            .state
            .iter()
            .map(|st| st.size)
            .collect();
        let mut parts: Vec<&[f32]> = Vec::with_capacity(sizes.len());
        let mut at = 0;
        for n in sizes {
            let end = (at + n).min(s.lstm.len());
            parts.push(&s.lstm[at..end]);
            at = end;
        }
        self.bundle.controller.set_state(&parts)?;
        if self.latch_len() > 0 {
            let tail = &s.lstm[at.min(s.lstm.len())..];
            let n = self.held.len().min(tail.len());
            self.held[..n].copy_from_slice(&tail[..n]);
            self.taken = tail.get(self.held.len()) == Some(&1.0);
        }
        Ok(())
    }
}
