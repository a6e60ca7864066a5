//! The policy: what the network decides in one control tick.
//!
//! One encoder pass on the newest image, then one controller step per joint, in the
//! manifest's joint order. Each step sees the features the manifest lists (latent, task
//! one-hot, optionally the arm's commanded pose ([`Policy::set_pose`]), the previously
//! sampled joint value, the joint-index one-hot), predicts a
//! mixture for its joint, and a value is sampled with bias *b* ([`mdn`]) and fed to the
//! next step. The LSTM state and the previous joint value carry across steps and ticks;
//! [`Policy::reset`] (a task change) clears both, and the pose. A bundle's latched latent
//! dimensions (`encoder.latched`, format 4) are taken from the task's first tick and held
//! for every later one: what the table looked like before the arm moved. The RNG is
//! seeded: a run is reproducible.
//!
//! All buffers are sized in [`Policy::new`]; [`Policy::tick`] allocates nothing itself
//! (tract allocates inside its runs; see `alloc_probe`).

pub mod mdn;
pub mod raw_golden;
mod snapshot;
pub use crate::rng;
pub use snapshot::Snapshot;

use crate::model::manifest::{FeatureBlock, MAX_JOINTS, SigmaActivation};
use crate::model::{Bundle, BundleError, MdnParams};
use mdn::{Mixture, SampleError};
use rng::Rng;
use thiserror::Error;

/// Why a tick (or a task change) failed.
#[derive(Debug, Error)]
pub enum PolicyError {
    /// Running the encoder or the controller failed.
    #[error(transparent)]
    Model(#[from] BundleError),
    /// Sampling a joint failed (a non-finite mixture value or sample, a bad component count).
    #[error("{joint}: {source}")]
    Sample {
        /// The joint, by index (`"joint 3"`).
        joint: &'static str,
        /// What went wrong.
        source: SampleError,
    },
    /// [`Policy::reset`] with a task index the model does not have.
    #[error("task {task} does not exist: the model has {tasks} tasks")]
    NoTask {
        /// The task index asked for.
        task: usize,
        /// Tasks the model has.
        tasks: usize,
    },
    /// A decision was asked for with no task selected.
    #[error("no task selected (call reset(task) first)")]
    Idle,
}

/// Where each feature block starts in the feature vector.
#[derive(Debug, Clone, Copy, Default)]
struct Layout {
    latent: Option<usize>,
    task: Option<usize>,
    pose: Option<usize>,
    prev: Option<usize>,
    joint: Option<usize>,
}

/// The network's decision per tick: encoder, one controller step per joint, sampling.
#[derive(Debug)]
pub struct Policy {
    bundle: Bundle,
    layout: Layout,
    latent: Vec<f32>,
    features: Vec<f32>,
    params: MdnParams,
    mixture: Mixture,
    activation: SigmaActivation,
    bias: f32,
    rng: Rng,
    joints: usize,
    tasks: usize,
    task: Option<usize>,
    prev: f32,
    pose: [f32; MAX_JOINTS],
    /// `encoder.latched`: the dimensions held, their values, whether this task took them.
    latched: Vec<usize>,
    held: Vec<f32>,
    taken: bool,
}

impl Policy {
    /// Wrap a loaded bundle. `bias` is the paper's b (0..=10).
    pub fn new(bundle: Bundle, bias: f32, seed: u64) -> Policy {
        let m = bundle.manifest();
        let mut layout = Layout::default();
        for (b, r) in m.block_ranges() {
            *match b {
                FeatureBlock::Latent => &mut layout.latent,
                FeatureBlock::Task => &mut layout.task,
                FeatureBlock::Pose => &mut layout.pose,
                FeatureBlock::PrevJoint => &mut layout.prev,
                FeatureBlock::JointIndex => &mut layout.joint,
            } = Some(r.start);
        }
        Policy {
            layout,
            latent: vec![0.0; m.encoder.latent_size],
            features: vec![0.0; m.feature_len()],
            params: MdnParams::new(m.mdn.components),
            mixture: Mixture::default(),
            activation: m.mdn.sigma_activation,
            bias: bias.clamp(0.0, 10.0),
            rng: Rng::new(seed),
            joints: m.joints.len(),
            tasks: m.tasks.len(),
            task: None,
            prev: 0.0,
            pose: [0.0; MAX_JOINTS],
            held: vec![0.0; m.encoder.latched.len()],
            latched: m.encoder.latched.clone(),
            taken: false,
            bundle,
        }
    }

    /// The bundle it runs.
    pub fn bundle(&self) -> &Bundle {
        &self.bundle
    }
    /// Give the bundle back.
    pub fn into_bundle(self) -> Bundle {
        self.bundle
    }
    /// Joints it predicts per tick.
    pub fn joints(&self) -> usize {
        self.joints
    }
    /// Values in the normalised CHW image [`encode`](Self::encode) takes.
    pub fn image_len(&self) -> usize {
        self.bundle.encoder.image_len()
    }
    /// The latent the next [`decide`](Self::decide) reads (the latched dimensions held).
    pub fn latent(&self) -> &[f32] {
        &self.latent
    }
    /// The selected task, `None` when idle.
    pub fn task(&self) -> Option<usize> {
        self.task
    }
    /// Set the bias *b*, clamped to 0..=10.
    pub fn set_bias(&mut self, b: f32) {
        self.bias = b.clamp(0.0, 10.0);
    }

    /// Whether the controller takes the arm's pose (a `pose` feature block): then the
    /// runtime calls [`set_pose`](Self::set_pose) before every tick.
    pub fn wants_pose(&self) -> bool {
        self.layout.pose.is_some()
    }

    /// Where the arm was commanded to be, in model units and manifest joint order (the
    /// first [`joints`](Self::joints) values of `pose` are used): the `pose` block of the
    /// next ticks' features. Does nothing for a controller without that block.
    pub fn set_pose(&mut self, pose: &[f32]) {
        let n = self.joints.min(pose.len());
        self.pose[..n].copy_from_slice(&pose[..n]);
        self.write_pose();
    }

    /// The pose the next tick's features hold.
    pub fn pose(&self) -> &[f32] {
        &self.pose[..self.joints]
    }

    fn write_pose(&mut self) {
        if let Some(at) = self.layout.pose {
            self.features[at..at + self.joints].copy_from_slice(&self.pose[..self.joints]);
        }
    }

    /// Start (or restart) `task`: zero the LSTM state, the previous joint value and the
    /// pose (the runtime sets the pose again before the task's first tick).
    pub fn reset(&mut self, task: usize) -> Result<(), PolicyError> {
        if task >= self.tasks {
            return Err(PolicyError::NoTask {
                task,
                tasks: self.tasks,
            });
        }
        self.bundle.controller.reset();
        self.prev = 0.0;
        self.pose = [0.0; MAX_JOINTS];
        self.write_pose();
        self.held.fill(0.0);
        self.taken = false;
        self.task = Some(task);
        if let Some(at) = self.layout.task {
            let onehot = &mut self.features[at..at + self.tasks];
            onehot.fill(0.0);
            onehot[task] = 1.0;
        }
        Ok(())
    }

    /// Forget the task (Idle).
    pub fn clear(&mut self) {
        self.task = None;
    }

    /// Encode a normalised CHW image into the latent used by the next [`decide`](Self::decide)
    /// (the latched dimensions: the first image's since the task began).
    pub fn encode(&mut self, image: &[f32]) -> Result<(), PolicyError> {
        self.bundle.encoder.encode(image, &mut self.latent)?;
        if !self.taken && self.task.is_some() {
            for (h, &d) in self.held.iter_mut().zip(&self.latched) {
                *h = self.latent[d];
            }
            self.taken = true;
        }
        for (&h, &d) in self.held.iter().zip(&self.latched) {
            self.latent[d] = h;
        }
        if let Some(at) = self.layout.latent {
            let n = self.latent.len();
            self.features[at..at + n].copy_from_slice(&self.latent);
        }
        Ok(())
    }

    /// Predict every joint, one at a time: `out[j]` is joint j's model value (manifest order).
    pub fn decide(&mut self, out: &mut [f32; MAX_JOINTS]) -> Result<(), PolicyError> {
        if self.task.is_none() {
            return Err(PolicyError::Idle);
        }
        let joints = self.joints;
        // Format 3: the tick's share of the steps, once (a no-op for older bundles).
        self.bundle.controller.begin_tick(&self.features)?;
        for (j, slot) in out.iter_mut().enumerate().take(joints) {
            self.step(j)?;
            let joint = joint_name(j);
            Mixture::from_params(&self.params, self.activation, self.bias, &mut self.mixture)
                .map_err(|source| PolicyError::Sample { joint, source })?;
            let y = self.mixture.sample(&mut self.rng);
            if !y.is_finite() {
                return Err(PolicyError::Sample {
                    joint,
                    source: SampleError::Overflow { value: y },
                });
            }
            *slot = y;
            self.prev = y;
        }
        Ok(())
    }

    /// One controller step for joint `j`: the previous value and the joint one-hot
    /// written into the features (in the manifest's block order), the mixture into
    /// `self.params`.
    fn step(&mut self, j: usize) -> Result<(), PolicyError> {
        if let Some(at) = self.layout.prev {
            self.features[at] = self.prev;
        }
        if let Some(at) = self.layout.joint {
            let onehot = &mut self.features[at..at + self.joints];
            onehot.fill(0.0);
            onehot[j] = 1.0;
        }
        self.bundle
            .controller
            .step(&self.features, &mut self.params)?;
        Ok(())
    }

    /// The raw mixture of the first joint of the first tick of `task` on `image`
    /// (state reset; `pose`, when given, in the `pose` block), through the same feature
    /// assembly as [`decide`](Self::decide): what the raw-image golden case checks. Leaves
    /// the policy idle.
    pub fn first_step(
        &mut self,
        task: usize,
        image: &[f32],
        pose: Option<&[f32]>,
    ) -> Result<(&[f32], &MdnParams), PolicyError> {
        self.reset(task)?;
        if let Some(p) = pose {
            self.set_pose(p);
        }
        self.encode(image)?;
        self.bundle.controller.begin_tick(&self.features)?;
        self.step(0)?;
        self.bundle.controller.reset();
        self.clear();
        Ok((&self.latent, &self.params))
    }

    /// One whole tick: encode, then decide.
    pub fn tick(&mut self, image: &[f32], out: &mut [f32; MAX_JOINTS]) -> Result<(), PolicyError> {
        self.encode(image)?;
        self.decide(out)
    }
}

/// Static names for errors (no allocation on the tick path).
fn joint_name(j: usize) -> &'static str {
    const NAMES: [&str; MAX_JOINTS] = [
        "joint 0", "joint 1", "joint 2", "joint 3", "joint 4", "joint 5", "joint 6", "joint 7",
    ];
    NAMES[j.min(MAX_JOINTS - 1)]
}

/// A policy moves between threads (live reload loads it off the control thread).
const _: () = {
    const fn is_send<T: Send>() {}
    is_send::<Policy>();
};
