//! Sampling a joint value from the mixture-density head, with the paper's bias *b*.
//!
//! - Mixing weights: `softmax(alpha_logits · (1 + b))` (the paper, eq. for α).
//! - Standard deviations: `σ = act(sigma_raw)` per the manifest (`exp` as in the paper,
//!   `softplus` as in roboinstruct-2), then biased to `min(σ^(1+b), σ·e^(−b))`. The first
//!   term is the paper's `exp(σ̂(1+b))` written for any activation; it sharpens only while
//!   σ < 1 and would *widen* a wide component, so it is bounded by Graves' `σ·e^(−b)`,
//!   which always sharpens. Both equal σ at b = 0; at b = 10 a sample lies within ~1e-4·σ
//!   of the chosen mean and the heaviest component is chosen all but surely.
//! - Non-finite parameters are an error, never a NaN joint.
//!
//! Everything works in fixed-size arrays; nothing allocates.

use super::rng::Rng;
use crate::model::MdnParams;
use crate::model::manifest::{MAX_COMPONENTS, SigmaActivation};
use thiserror::Error;

/// Why the head's outputs cannot be sampled.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SampleError {
    /// A parameter is NaN or infinite (or σ became so after its activation and bias).
    #[error("mixture parameter {what}[{index}] is {value} (the model produced a non-finite value)")]
    NonFinite {
        /// Which: "mu", "sigma_raw", "alpha_logits", or "sigma" (after the activation).
        what: &'static str,
        /// Component index.
        index: usize,
        /// The non-finite value.
        value: f32,
    },
    /// The sample itself overflowed `f32` (σ or μ far outside any joint's range: an
    /// untrained or diverged head).
    #[error(
        "the sampled value is {value}: the mixture's mu/sigma are far too large for a joint \
         value (an untrained or diverged model head)"
    )]
    Overflow {
        /// The sampled value.
        value: f32,
    },
    /// The component count is 0 or over `MAX_COMPONENTS`.
    #[error("mixture has {0} components; 1..={MAX_COMPONENTS} expected")]
    Size(usize),
}

/// A biased mixture, ready to sample.
#[derive(Debug, Clone)]
pub struct Mixture {
    /// Number of components in use (the first `len` entries of each array).
    pub len: usize,
    /// Mixing weights (biased softmax), summing to 1.
    pub weight: [f64; MAX_COMPONENTS],
    /// Component means.
    pub mu: [f64; MAX_COMPONENTS],
    /// Component standard deviations, biased.
    pub sigma: [f64; MAX_COMPONENTS],
}

impl Default for Mixture {
    fn default() -> Self {
        Mixture {
            len: 0,
            weight: [0.0; MAX_COMPONENTS],
            mu: [0.0; MAX_COMPONENTS],
            sigma: [0.0; MAX_COMPONENTS],
        }
    }
}

fn finite(what: &'static str, v: &[f32]) -> Result<(), SampleError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(SampleError::NonFinite {
            what,
            index,
            value: v[index],
        }),
        None => Ok(()),
    }
}

impl Mixture {
    /// Apply the activations and the bias `b` to the raw head outputs.
    pub fn from_params(
        p: &MdnParams,
        act: SigmaActivation,
        b: f32,
        out: &mut Mixture,
    ) -> Result<(), SampleError> {
        let k = p.len;
        if k == 0 || k > MAX_COMPONENTS {
            return Err(SampleError::Size(k));
        }
        finite("mu", p.mu())?;
        finite("sigma_raw", p.sigma_raw())?;
        finite("alpha_logits", p.alpha_logits())?;
        let sharp = 1.0 + f64::from(b.clamp(0.0, 10.0));
        let b = sharp - 1.0;
        let max = p
            .alpha_logits()
            .iter()
            .fold(f32::NEG_INFINITY, |m, &x| m.max(x));
        let mut total = 0.0;
        for i in 0..k {
            let w = ((f64::from(p.alpha_logits[i]) - f64::from(max)) * sharp).exp();
            out.weight[i] = w;
            total += w;
            let raw = f64::from(p.sigma_raw[i]);
            let sigma = match act {
                SigmaActivation::Exp => raw.exp(),
                // ln(1 + e^x), stable for large |x|.
                SigmaActivation::Softplus => raw.max(0.0) + (-raw.abs()).exp().ln_1p(),
            };
            let biased = sigma.powf(sharp).min(sigma * (-b).exp());
            if !biased.is_finite() {
                return Err(SampleError::NonFinite {
                    what: "sigma",
                    index: i,
                    value: sigma as f32,
                });
            }
            out.sigma[i] = biased;
            out.mu[i] = f64::from(p.mu[i]);
        }
        for w in &mut out.weight[..k] {
            *w /= total;
        }
        out.len = k;
        Ok(())
    }

    /// Index of the heaviest component.
    pub fn heaviest(&self) -> usize {
        (0..self.len).fold(0, |best, i| {
            if self.weight[i] > self.weight[best] {
                i
            } else {
                best
            }
        })
    }

    /// Draw one value: pick a component by weight, then a normal around its mean.
    pub fn sample(&self, rng: &mut Rng) -> f32 {
        let u = rng.uniform();
        let mut acc = 0.0;
        let mut pick = self.len - 1;
        for i in 0..self.len {
            acc += self.weight[i];
            if u < acc {
                pick = i;
                break;
            }
        }
        (self.mu[pick] + self.sigma[pick] * rng.normal()) as f32
    }

    /// Mean and variance of the mixture (for tests and diagnostics).
    pub fn moments(&self) -> (f64, f64) {
        let k = self.len;
        let mean: f64 = (0..k).map(|i| self.weight[i] * self.mu[i]).sum();
        let second: f64 = (0..k)
            .map(|i| self.weight[i] * (self.sigma[i].powi(2) + self.mu[i].powi(2)))
            .sum();
        (mean, second - mean * mean)
    }
}
