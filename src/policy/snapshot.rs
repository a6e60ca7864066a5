//! [`Snapshot`]: everything that decides the policy's next tick besides the image — the
//! task, the previous joint value, the arm's pose (a `pose` feature block), the sampler's
//! RNG and the LSTM state. The flight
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
    /// The controller's state tensors, concatenated in the manifest's order.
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
            .sum();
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
        Ok(())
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
        Ok(())
    }
}
