//! Deliberate disturbances of a scripted demonstration, so a trained policy learns how to
//! come back to the task when it is off course (DART: Laskey et al., "DART: Noise
//! Injection for Robust Imitation Learning", 2017).
//!
//! A policy trained on perfect demonstrations has only seen the states the teacher
//! visits; its first small error puts it where it has no example, and errors add up. A
//! person teaching a real arm corrects it when it drifts; in the simulator the scripted
//! demonstrator does: [`Perturbation`] pushes its commands off course now and then, the
//! arm really goes there (the physics sees it, so does the camera), and when the push
//! ends the demonstrator's own command — where the arm should be — follows. The recorder
//! flags the pushed steps ([`crate::dataset::flags::PERTURBED`]): a trainer uses their
//! pictures and poses as inputs but not their commands as targets, so the targets it
//! learns are the corrections.
//!
//! The pushes come in bursts: after a quiet gap of [`GAP_S`], the offset of each arm joint
//! (the gripper is left alone: opening it would drop what it holds) ramps from zero to a
//! Gaussian draw of σ µs over a burst of [`BURST_S`], then stops. All of it is drawn from
//! the episode's seed: a recording stays the same on any machine.

use crate::rng::Rng;

/// Quiet time between bursts, seconds (uniform within).
pub const GAP_S: (f32, f32) = (1.0, 3.0);
/// Length of a burst, seconds (uniform within).
pub const BURST_S: (f32, f32) = (0.4, 1.0);
/// An offset is drawn within ± this many σ.
const CLIP_SIGMAS: f32 = 2.5;
/// The gripper's index in the demonstrator's joint order (`JOINT_NAMES`).
const GRIPPER: usize = 5;

/// The disturbance of one episode (see the module docs).
#[derive(Debug, Clone)]
pub struct Perturbation {
    sigma_us: f32,
    rng: Rng,
    start: f32,
    end: f32,
    target: [f32; 6],
}

impl Perturbation {
    /// Bursts of offsets with standard deviation `sigma_us` µs per arm joint, drawn from
    /// `seed`. A `sigma_us` of zero (or below, or not finite) never disturbs.
    pub fn new(sigma_us: f32, seed: u64) -> Perturbation {
        let sigma_us = if sigma_us.is_finite() {
            sigma_us.max(0.0)
        } else {
            0.0
        };
        let mut p = Perturbation {
            sigma_us,
            rng: Rng::new(seed ^ 0xDA27_0000_D157_0B5E),
            start: 0.0,
            end: 0.0,
            target: [0.0; 6],
        };
        p.draw(0.0);
        p
    }

    fn uniform(&mut self, (lo, hi): (f32, f32)) -> f32 {
        lo + (hi - lo) * self.rng.uniform() as f32
    }

    /// The next burst, after `from` seconds.
    fn draw(&mut self, from: f32) {
        self.start = from + self.uniform(GAP_S);
        self.end = self.start + self.uniform(BURST_S);
        for i in 0..6 {
            let z = (self.rng.normal() as f32).clamp(-CLIP_SIGMAS, CLIP_SIGMAS);
            self.target[i] = if i == GRIPPER { 0.0 } else { z * self.sigma_us };
        }
    }

    /// The offset to add to the command at `t` seconds into the episode (the
    /// demonstrator's joint order), or `None` outside a burst. Call with increasing `t`.
    pub fn at(&mut self, t: f32) -> Option<[f32; 6]> {
        if self.sigma_us == 0.0 {
            return None;
        }
        while t >= self.end {
            let end = self.end;
            self.draw(end);
        }
        if t < self.start {
            return None;
        }
        let k = (t - self.start) / (self.end - self.start);
        Some(self.target.map(|v| v * k))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(sigma: f32, seed: u64) -> Vec<Option<[f32; 6]>> {
        let mut p = Perturbation::new(sigma, seed);
        (0..900).map(|k| p.at(k as f32 / 30.0)).collect()
    }

    #[test]
    fn bursts_come_and_go_within_their_bounds() {
        let steps = run(40.0, 7);
        let on = steps.iter().filter(|s| s.is_some()).count();
        // 30 s: bursts of 0.4–1 s after gaps of 1–3 s are on between 1/8 and 1/2 of the time.
        assert!(
            (900 / 8..=900 / 2).contains(&on),
            "{on} of 900 steps disturbed"
        );
        let mut starts = 0;
        for (k, s) in steps.iter().enumerate() {
            if let Some(o) = s {
                assert_eq!(o[GRIPPER], 0.0, "step {k}: the gripper is never pushed");
                assert!(
                    o.iter().all(|v| v.abs() <= 2.5 * 40.0 + 1e-3),
                    "step {k}: {o:?}"
                );
                if k == 0 || steps[k - 1].is_none() {
                    starts += 1;
                    // A burst ramps in from (nearly) nothing.
                    assert!(
                        o.iter().all(|v| v.abs() < 0.1 * 2.5 * 40.0),
                        "step {k}: {o:?}"
                    );
                }
            }
        }
        assert!((7..=25).contains(&starts), "{starts} bursts in 30 s");
        assert!(
            steps[..30].iter().all(Option::is_none),
            "quiet for the first second"
        );
        assert!(
            steps
                .iter()
                .flatten()
                .any(|o| o.iter().any(|v| v.abs() > 20.0)),
            "some push is larger than half a sigma"
        );
    }

    #[test]
    fn drawn_from_the_seed_and_off_at_zero_sigma() {
        assert_eq!(run(40.0, 7), run(40.0, 7));
        assert_ne!(run(40.0, 7), run(40.0, 8));
        assert!(run(0.0, 7).iter().all(Option::is_none));
        assert!(run(f32::NAN, 7).iter().all(Option::is_none));
        assert!(run(-5.0, 7).iter().all(Option::is_none));
    }
}
