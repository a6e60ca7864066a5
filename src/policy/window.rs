//! The last ticks a windowed policy replays (see [`super::Policy::set_state_window`]):
//! each tick's features and decided joints, in a ring sized once.

use crate::model::manifest::MAX_JOINTS;

/// Up to `cap` past ticks, oldest first when read.
#[derive(Debug)]
pub(super) struct History {
    cap: usize,
    flen: usize,
    features: Vec<f32>,
    outs: Vec<[f32; MAX_JOINTS]>,
    head: usize,
    count: usize,
}

impl History {
    /// Room for `cap` ticks of `flen` features.
    pub(super) fn new(cap: usize, flen: usize) -> History {
        History {
            cap,
            flen,
            features: vec![0.0; cap * flen],
            outs: vec![[0.0; MAX_JOINTS]; cap],
            head: 0,
            count: 0,
        }
    }

    /// Forget every tick (a task change).
    pub(super) fn clear(&mut self) {
        self.head = 0;
        self.count = 0;
    }

    /// Keep one tick, dropping the oldest when full.
    pub(super) fn push(&mut self, features: &[f32], out: &[f32; MAX_JOINTS]) {
        if self.cap == 0 {
            return;
        }
        let at = self.head * self.flen;
        self.features[at..at + self.flen].copy_from_slice(features);
        self.outs[self.head] = *out;
        self.head = (self.head + 1) % self.cap;
        self.count = (self.count + 1).min(self.cap);
    }

    /// Ticks held.
    pub(super) fn len(&self) -> usize {
        self.count
    }

    /// Tick `k` of those held, 0 the oldest.
    pub(super) fn get(&self, k: usize) -> (&[f32], &[f32; MAX_JOINTS]) {
        let slot = (self.head + self.cap - self.count + k) % self.cap;
        let at = slot * self.flen;
        (&self.features[at..at + self.flen], &self.outs[slot])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_newest_in_order() {
        let mut h = History::new(3, 2);
        for t in 0..5 {
            let mut o = [0.0; MAX_JOINTS];
            o[0] = t as f32;
            h.push(&[t as f32, -(t as f32)], &o);
        }
        assert_eq!(h.len(), 3);
        for k in 0..3 {
            let (f, o) = h.get(k);
            assert_eq!(f, &[(k + 2) as f32, -((k + 2) as f32)]);
            assert_eq!(o[0], (k + 2) as f32);
        }
        h.clear();
        assert_eq!(h.len(), 0);
    }
}
