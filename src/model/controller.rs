//! The controller: one step of the 3-layer LN-LSTM with its mixture-density head.
//!
//! The recurrent state (h, c of every layer) lives here as tract values and is carried
//! from one step to the next without copying; [`Controller::reset`] zeroes it (task change).
//!
//! A format-3 bundle also has a context graph (`[controller.context]`): the per-tick share
//! of the steps (the latent's part of the LSTM's input products), which
//! [`Controller::begin_tick`] computes once a tick from the features with the per-step
//! blocks zeroed, and which every step of the tick then takes as an input. Without one,
//! `begin_tick` does nothing.
//!
//! The features reach the graphs as the manifest's `controller.features_input` says: one
//! tensor of the whole vector, or one tensor per block (then the context graph takes only
//! the tick-constant blocks' tensors). Callers always hand over the whole feature vector;
//! each input gets its range of it ([`Feed`]).

use super::BundleError;
use super::manifest::{FeaturesInput, MAX_COMPONENTS, Manifest};
use super::net::{Net, Port, as_f32};
use std::ops::Range;
use std::path::Path;
use tract_onnx::prelude::TValue;

/// Per-node wall times of a profiled run: `(node, op, total)`, largest first.
pub type NodeTimes = Vec<(String, String, std::time::Duration)>;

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
    context: Option<Context>,
    features: usize,
    /// The step graph's feature inputs, in input order.
    feeds: Vec<Feed>,
    components: usize,
    /// What a step takes after its features: the context (format 3), then the state.
    fed: Vec<TValue>,
    zero_state: Vec<TValue>,
}

/// The format-3 context graph and what it needs each tick.
#[derive(Debug)]
struct Context {
    net: Net,
    /// Its feature inputs: the whole vector with the per-step blocks zeroed, or the
    /// tick-constant blocks' own inputs.
    feeds: Vec<Feed>,
    /// Whether `fed[0]` holds a context computed since the last reset.
    ready: bool,
}

/// One feature input of a graph: the range of the feature vector it takes, and ranges
/// (relative to its start) written as zeros.
#[derive(Debug, Clone)]
struct Feed {
    range: Range<usize>,
    zero: Vec<Range<usize>>,
}

impl Feed {
    fn plain(range: Range<usize>) -> Feed {
        Feed {
            range,
            zero: Vec::new(),
        }
    }
}

/// Write `features` into `net`'s first `feeds.len()` inputs.
fn write_feeds(net: &mut Net, feeds: &[Feed], features: &[f32]) -> Result<(), BundleError> {
    for (i, f) in feeds.iter().enumerate() {
        net.write_input(i, |buf| {
            buf.copy_from_slice(&features[f.range.clone()]);
            for z in &f.zero {
                buf[z.clone()].fill(0.0);
            }
        })?;
    }
    Ok(())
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
        let explain = format!(
            "controller.features = {}: {} values, from encoder.latent_size, the {} tasks and \
             the {} joints",
            blocks.join(" + "),
            features,
            m.tasks.len(),
            m.joints.len()
        );
        let feature_inputs = m.feature_inputs();
        let per_block = matches!(c.features_input, FeaturesInput::PerBlock(_));
        let port = |i: usize, (name, r): &(&str, Range<usize>)| {
            let why = match per_block {
                true => format!(
                    "controller.features_input[{i}] takes the {} block, {} values; {explain}",
                    c.features[i].name(),
                    r.len()
                ),
                false => explain.clone(),
            };
            Port::new(name, &[1, r.len()]).explained(why)
        };
        let mut inputs: Vec<Port> = feature_inputs
            .iter()
            .enumerate()
            .map(|(i, f)| port(i, f))
            .collect();
        let feeds: Vec<Feed> = feature_inputs
            .iter()
            .map(|(_, r)| Feed::plain(r.clone()))
            .collect();
        if let Some(x) = &c.context {
            inputs.push(
                Port::new(&x.output, &[1, x.size])
                    .explained(format!("controller.context.size = {}", x.size)),
            );
        }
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
        let mut fed = zero_state.clone();
        let context = match &c.context {
            None => None,
            Some(x) => {
                let (ports, cfeeds): (Vec<Port>, Vec<Feed>) = match &c.features_input {
                    FeaturesInput::One(_) => {
                        let zero = m
                            .block_ranges()
                            .filter_map(|(b, r)| b.per_step().then_some(r))
                            .collect();
                        let range = 0..features;
                        (
                            vec![port(0, &feature_inputs[0])],
                            vec![Feed { range, zero }],
                        )
                    }
                    FeaturesInput::PerBlock(_) => feature_inputs
                        .iter()
                        .enumerate()
                        .filter(|(i, _)| !c.features[*i].per_step())
                        .map(|(i, f)| (port(i, f), Feed::plain(f.1.clone())))
                        .unzip(),
                };
                let output = Port::new(&x.output, &[1, x.size]);
                let cnet = Net::load(
                    &dir.join(&x.file),
                    "controller context",
                    &ports,
                    &[output],
                    max_tensor_bytes,
                )?;
                fed.insert(0, cnet.zeros(&[1, x.size])?);
                Some(Context {
                    net: cnet,
                    feeds: cfeeds,
                    ready: false,
                })
            }
        };
        Ok(Controller {
            net,
            context,
            features,
            feeds,
            components: k,
            fed,
            zero_state,
        })
    }

    /// Whether the bundle has a context graph (format 3), run by [`Controller::begin_tick`].
    pub fn has_context(&self) -> bool {
        self.context.is_some()
    }

    /// Index in `fed` of the first state tensor: after the context, if any.
    fn first_state(&self) -> usize {
        usize::from(self.context.is_some())
    }

    /// Start a tick: with a context graph, compute the tick's context from `features` (the
    /// tick's latent, task and pose; the per-step blocks are zeroed here). Call it after
    /// writing those blocks and before the tick's first [`Controller::step`]; a no-op for
    /// bundles without one.
    pub fn begin_tick(&mut self, features: &[f32]) -> Result<(), BundleError> {
        let want = self.features;
        let Some(cx) = self.context.as_mut() else {
            return Ok(());
        };
        check_len(&cx.net, "context", want, features)?;
        write_feeds(&mut cx.net, &cx.feeds, features)?;
        let mut res = cx.net.run(cx.feeds.len(), &[])?;
        std::mem::swap(&mut self.fed[0], &mut res[0]);
        cx.ready = true;
        Ok(())
    }

    /// Run under `t` (see [`super::Bundle::set_threads`]).
    pub(crate) fn set_threads(&mut self, t: super::net::Threads) {
        if let Some(cx) = self.context.as_mut() {
            cx.net.set_threads(t.clone());
        }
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
        let first = self.first_state();
        self.fed[first..].clone_from_slice(&self.zero_state);
        if let Some(cx) = self.context.as_mut() {
            cx.ready = false;
        }
    }

    /// Replace the state (golden-vector replay). `values[i]` is state input i.
    pub fn set_state(&mut self, values: &[&[f32]]) -> Result<(), BundleError> {
        let first = self.first_state();
        for (slot, v) in self.fed[first..].iter_mut().zip(values) {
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
        as_f32(self.net.file(), &self.fed[self.first_state() + i])
    }

    /// Per-node wall time of `runs` steps from the current state with the last written
    /// features (`armpilot bench --profile`): `(node, op, total)`, largest first.
    pub fn profile(&mut self, runs: usize) -> Result<NodeTimes, BundleError> {
        let fed = self.fed.clone();
        self.net.profile(self.feeds.len(), &fed, runs)
    }

    /// The same for the context graph (format 3), with its last written input; `None`
    /// without one.
    pub fn profile_context(&mut self, runs: usize) -> Option<Result<NodeTimes, BundleError>> {
        let cx = self.context.as_mut()?;
        Some(cx.net.profile(cx.feeds.len(), &[], runs))
    }

    /// One step: `features` in, mixture parameters out, state carried.
    pub fn step(&mut self, features: &[f32], out: &mut MdnParams) -> Result<(), BundleError> {
        check_len(&self.net, "step", self.features, features)?;
        if self.context.as_ref().is_some_and(|cx| !cx.ready) {
            return Err(BundleError::Run {
                file: self.net.file().to_string(),
                what: "step before begin_tick: a format-3 controller needs the tick's context \
                       first"
                    .into(),
            });
        }
        write_feeds(&mut self.net, &self.feeds, features)?;
        let mut res = self.net.run(self.feeds.len(), &self.fed)?;
        let file = self.net.file();
        let k = self.components;
        out.len = k;
        out.mu[..k].copy_from_slice(as_f32(file, &res[0])?);
        out.sigma_raw[..k].copy_from_slice(as_f32(file, &res[1])?);
        out.alpha_logits[..k].copy_from_slice(as_f32(file, &res[2])?);
        let first = self.first_state();
        for (i, slot) in self.fed[first..].iter_mut().enumerate() {
            // Moving the value out of tract's output vector: a refcount move, no copy.
            std::mem::swap(slot, &mut res[3 + i]);
        }
        Ok(())
    }
}

/// `features` must be `want` long for `net`'s `what` run.
fn check_len(net: &Net, what: &str, want: usize, features: &[f32]) -> Result<(), BundleError> {
    if features.len() == want {
        return Ok(());
    }
    Err(BundleError::Run {
        file: net.file().to_string(),
        what: format!("{what}: {want} features expected, got {}", features.len()),
    })
}
