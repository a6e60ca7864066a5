//! The controller: one step of the 3-layer LN-LSTM with its mixture-density head.
//!
//! The recurrent state (h, c of every layer) lives here as tract values and is carried
//! from one step to the next without copying; [`Controller::reset`] zeroes it (task change).

use super::BundleError;
use super::manifest::{MAX_COMPONENTS, Manifest};
use super::net::{Net, Port, as_f32};
use std::path::Path;
use tract_onnx::prelude::TValue;

/// The raw mixture parameters of one step (before softmax/exp and the bias).
#[derive(Debug, Clone)]
pub struct MdnParams {
    /// Mixture components in use; only the first `len` entries of each array count.
    pub len: usize,
    /// Component means.
    pub mu: [f32; MAX_COMPONENTS],
    /// Component standard deviations before the activation (`exp` or `softplus`).
    pub sigma_raw: [f32; MAX_COMPONENTS],
    /// Mixture-weight logits (before softmax).
    pub alpha_logits: [f32; MAX_COMPONENTS],
}

impl MdnParams {
    /// All zeros, for `len` components.
    pub fn new(len: usize) -> Self {
        MdnParams {
            len,
            mu: [0.0; MAX_COMPONENTS],
            sigma_raw: [0.0; MAX_COMPONENTS],
            alpha_logits: [0.0; MAX_COMPONENTS],
        }
    }
    /// The `len` means in use.
    pub fn mu(&self) -> &[f32] {
        &self.mu[..self.len]
    }
    /// The `len` raw standard deviations in use.
    pub fn sigma_raw(&self) -> &[f32] {
        &self.sigma_raw[..self.len]
    }
    /// The `len` weight logits in use.
    pub fn alpha_logits(&self) -> &[f32] {
        &self.alpha_logits[..self.len]
    }
}

/// The loaded controller network and its recurrent state.
#[derive(Debug)]
pub struct Controller {
    net: Net,
    features: usize,
    components: usize,
    state: Vec<TValue>,
    zero_state: Vec<TValue>,
}

impl Controller {
    /// Load the manifest's controller file from `dir`, checked against the manifest; state zeroed.
    pub fn load(
        dir: &Path,
        m: &Manifest,
        max_tensor_bytes: u64,
    ) -> Result<Controller, BundleError> {
        let c = &m.controller;
        let k = m.mdn.components;
        let features = m.feature_len();
        let blocks: Vec<String> = c
            .features
            .iter()
            .map(|b| format!("{} {}", b.name(), m.block_len(*b)))
            .collect();
        let mut inputs = vec![
            Port::new(&c.features_input, &[1, features]).explained(format!(
                "controller.features = {}: {} values, from encoder.latent_size, the {} tasks \
             and the {} joints",
                blocks.join(" + "),
                features,
                m.tasks.len(),
                m.joints.len()
            )),
        ];
        inputs.extend(c.state.iter().map(|s| Port::new(&s.input, &[1, s.size])));
        let mut outputs = vec![
            Port::new(&c.mu, &[1, k]),
            Port::new(&c.sigma, &[1, k]),
            Port::new(&c.alpha, &[1, k]),
        ];
        outputs.extend(c.state.iter().map(|s| Port::new(&s.output, &[1, s.size])));
        let net = Net::load(
            &dir.join(&c.file),
            "controller",
            &inputs,
            &outputs,
            max_tensor_bytes,
        )?;
        let zero_state = c
            .state
            .iter()
            .map(|s| net.zeros(&[1, s.size]))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Controller {
            net,
            features,
            components: k,
            state: zero_state.clone(),
            zero_state,
        })
    }

    /// Run under `t` (see [`super::Bundle::set_threads`]).
    pub(crate) fn set_threads(&mut self, t: super::net::Threads) {
        self.net.set_threads(t);
    }

    /// Length of the features input of one step.
    pub fn feature_len(&self) -> usize {
        self.features
    }
    /// Mixture components of the head.
    pub fn components(&self) -> usize {
        self.components
    }

    /// Zero the recurrent state (a new task, or a new episode).
    pub fn reset(&mut self) {
        self.state.clone_from_slice(&self.zero_state);
    }

    /// Replace the state (golden-vector replay). `values[i]` is state input i.
    pub fn set_state(&mut self, values: &[&[f32]]) -> Result<(), BundleError> {
        for (slot, v) in self.state.iter_mut().zip(values) {
            let shape = [1, v.len()];
            let t = tract_onnx::prelude::Tensor::from_shape(&shape, v).map_err(|e| {
                BundleError::Run {
                    file: self.net.file().to_string(),
                    what: e.to_string(),
                }
            })?;
            *slot = t.into();
        }
        Ok(())
    }

    /// The current state, state input i at index i.
    pub fn state(&self, i: usize) -> Result<&[f32], BundleError> {
        as_f32(self.net.file(), &self.state[i])
    }

    /// Per-node wall time of `runs` steps from the current state with the last written
    /// features (`armpilot bench --profile`): `(node, op, total)`, largest first.
    pub fn profile(
        &mut self,
        runs: usize,
    ) -> Result<Vec<(String, String, std::time::Duration)>, BundleError> {
        let fed = self.state.clone();
        self.net.profile(1, &fed, runs)
    }

    /// One step: `features` in, mixture parameters out, state carried.
    pub fn step(&mut self, features: &[f32], out: &mut MdnParams) -> Result<(), BundleError> {
        if features.len() != self.features {
            return Err(BundleError::Run {
                file: self.net.file().to_string(),
                what: format!(
                    "step: {} features expected, got {}",
                    self.features,
                    features.len()
                ),
            });
        }
        self.net
            .write_input(0, |buf| buf.copy_from_slice(features))?;
        let mut res = self.net.run(1, &self.state)?;
        let file = self.net.file();
        let k = self.components;
        out.len = k;
        out.mu[..k].copy_from_slice(as_f32(file, &res[0])?);
        out.sigma_raw[..k].copy_from_slice(as_f32(file, &res[1])?);
        out.alpha_logits[..k].copy_from_slice(as_f32(file, &res[2])?);
        for (i, slot) in self.state.iter_mut().enumerate() {
            // Moving the value out of tract's output vector: a refcount move, no copy.
            std::mem::swap(slot, &mut res[3 + i]);
        }
        Ok(())
    }
}
