//! `manifest.toml`: the contract between the trainer (PyTorch, `tools/`) and this runtime.
//!
//! Parsed with `deny_unknown_fields` and checked once by [`Manifest::validate`]; every
//! later stage (loading the ONNX files, sampling, the board compatibility check) relies
//! on what is checked here. See README "Bundle format" for an annotated example.

pub use crate::field::FieldError;
use serde::Deserialize;
use std::collections::BTreeMap;

/// Newest format version this runtime reads (format 4: `encoder.latched`; format 3: the
/// optional `[controller.context]` graph, run once a tick).
pub const FORMAT_VERSION: u32 = 4;
/// The oldest bundle format this runtime still reads (format 1: no raw-image golden case).
pub const OLDEST_FORMAT_VERSION: u32 = 1;
/// Upper bounds of the fixed-size buffers in the policy (checked at load).
pub const MAX_JOINTS: usize = 8;
/// Most task names a manifest may list.
pub const MAX_TASKS: usize = 8;
/// Most mixture components (`mdn.components`) a model may have.
pub const MAX_COMPONENTS: usize = 64;

/// A parsed `manifest.toml`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Bundle format version: [`OLDEST_FORMAT_VERSION`]..=[`FORMAT_VERSION`].
    pub format_version: u32,
    /// `[model]`: name, version and description.
    pub model: ModelInfo,
    /// `[image]`: the encoder's input image.
    pub image: ImageSpec,
    /// `[encoder]`: the encoder network.
    pub encoder: EncoderSpec,
    /// `[controller]`: the recurrent controller network.
    pub controller: ControllerSpec,
    /// `[mdn]`: the mixture-density head.
    pub mdn: MdnSpec,
    /// `[control]`: control-loop settings.
    pub control: ControlSpec,
    /// Task names, in one-hot order.
    pub tasks: Vec<String>,
    /// Joints in prediction order (the paper: base, shoulder, elbow, wrist, wrist_rotate, gripper).
    pub joints: Vec<JointSpec>,
    /// sha256 (lower-case hex) of every other file in the bundle, by file name.
    pub files: BTreeMap<String, String>,
    /// `[golden]`: golden vectors for `armpilot check`, if the bundle has them.
    pub golden: Option<GoldenSpec>,
}

/// `[model]`: identifies the trained model.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelInfo {
    /// Model name (non-empty).
    pub name: String,
    /// Model version (non-empty).
    pub version: String,
    /// Free-text description; empty if absent.
    #[serde(default)]
    pub description: String,
}

/// Channel order of the network's input image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ChannelOrder {
    /// Red, green, blue.
    Rgb,
    /// Blue, green, red.
    Bgr,
}

/// Memory layout of the network's input tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// Batch, channel, height, width (`[1, 3, height, width]`).
    Nchw,
}

/// Input image: `value = (pixel / 255 - mean[c]) / std[c]`, after cropping the source
/// frame to `crop` (fractions `[x0, y0, x1, y1]` of the raw frame) and resizing.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageSpec {
    /// Input width in pixels (8..=1024).
    pub width: usize,
    /// Input height in pixels (8..=1024).
    pub height: usize,
    /// Channel order of the input (and of `mean`/`std`).
    pub channel_order: ChannelOrder,
    /// Tensor layout of the input.
    pub layout: Layout,
    /// Per-channel mean subtracted after scaling to 0..1.
    pub mean: [f32; 3],
    /// Per-channel standard deviation divided by (finite, > 0).
    pub std: [f32; 3],
    /// Crop `[x0, y0, x1, y1]` as fractions of the raw frame; default the whole frame.
    #[serde(default = "full_crop")]
    pub crop: [f32; 4],
}

fn autoregressive_default() -> bool {
    true
}

fn full_crop() -> [f32; 4] {
    [0.0, 0.0, 1.0, 1.0]
}

/// `[encoder]`: the image encoder network.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderSpec {
    /// ONNX file name inside the bundle.
    pub file: String,
    /// Name of the single input, shape `[1, 3, height, width]`.
    pub input: String,
    /// Name of output 0, the latent mean, shape `[1, latent_size]`.
    pub output: String,
    /// Length of the latent vector (1..=4096).
    pub latent_size: usize,
    /// Latent dimensions the policy holds, for the whole task, at their value on the
    /// task's first tick (format 4; ascending, each below `latent_size`, at most a quarter
    /// of it). A trainer writes there what the picture says before the arm moves — where
    /// the objects stood — which later pictures, the arm in front of them, no longer say.
    /// Default: none.
    #[serde(default)]
    pub latched: Vec<usize>,
}

/// A block of the controller's feature vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureBlock {
    /// The encoder's latent (latent_size values).
    Latent,
    /// Task one-hot (tasks.len() values).
    Task,
    /// Where the arm was commanded to be before this tick: every joint in model units
    /// (`(pulse - pulse_offset) / pulse_scale`, manifest joint order), the same for all the
    /// tick's steps; zeros until the runtime sets it (joints.len() values). The paper's
    /// controller has no such input; trainers that give the policy the robot's state
    /// (LeRobot's `observation.state`) do.
    Pose,
    /// The previously sampled joint value (1 value; 0 before the first joint of the first tick).
    PrevJoint,
    /// One-hot of the joint being predicted (joints.len() values).
    JointIndex,
}

impl FeatureBlock {
    /// Its name in `controller.features`.
    pub fn name(self) -> &'static str {
        match self {
            FeatureBlock::Latent => "latent",
            FeatureBlock::Task => "task",
            FeatureBlock::Pose => "pose",
            FeatureBlock::PrevJoint => "prev_joint",
            FeatureBlock::JointIndex => "joint_index",
        }
    }

    /// Whether it changes between a tick's steps (`prev_joint`, `joint_index`); the other
    /// blocks hold for the whole tick (what a format-3 context graph may read).
    pub fn per_step(self) -> bool {
        matches!(self, FeatureBlock::PrevJoint | FeatureBlock::JointIndex)
    }
}

/// One recurrent state tensor of the controller, carried from step to step.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateSpec {
    /// Name of the controller input that takes the state.
    pub input: String,
    /// Name of the controller output that gives the next state.
    pub output: String,
    /// State length; the tensor's shape is `[1, size]` (1..=4096).
    pub size: usize,
}

/// One controller step. Inputs, in this order: the features — `features_input` `[1, F]`,
/// or (format 3, [`FeaturesInput::PerBlock`]) one `[1, len]` input per block — then (format
/// 3, with a [`ContextSpec`]) `context.output` `[1, context.size]`, then each
/// `state[i].input` `[1, size]`. Outputs, in this order: `mu`, `sigma`, `alpha` (each
/// `[1, mdn.components]`), then each `state[i].output`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSpec {
    /// ONNX file name inside the bundle.
    pub file: String,
    /// The feature vector's input: one name, or one per block (see [`FeaturesInput`]).
    pub features_input: FeaturesInput,
    /// Feature blocks, concatenated in this order.
    pub features: Vec<FeatureBlock>,
    /// Whether joint j's step sees joint j−1's sampled value (the paper's autoregressive
    /// head; default `true`). `false`: the paper's "no autoregressive" ablation, every joint
    /// predicted from one LSTM step per tick. Such a bundle keeps the per-joint call, so the
    /// runtime runs both alike: its graph steps the LSTM at the tick's first joint, holds
    /// the state for the others and picks joint j's mixture by the joint one-hot; its
    /// features have no `prev_joint` block and need `joint_index`.
    #[serde(default = "autoregressive_default")]
    pub autoregressive: bool,
    /// Recurrent state tensors, in input/output order.
    pub state: Vec<StateSpec>,
    /// Name of the output with the component means.
    pub mu: String,
    /// Name of the output with the raw component widths (before [`SigmaActivation`]).
    pub sigma: String,
    /// Name of the output with the component weight logits.
    pub alpha: String,
    /// `[controller.context]` (format 3): the graph run once a tick before the joints' steps.
    #[serde(default)]
    pub context: Option<ContextSpec>,
}

/// `controller.features_input`: how the step graph takes its features.
///
/// `features_input = "features"`: one `[1, F]` tensor, the blocks concatenated in
/// `features` order (what `tools/armpilot_export` writes). `features_input = ["z", "task",
/// "prev", "joint"]` (format 3 or later): one tensor per block, named in `features` order,
/// each `[1, block length]` — the form controllers from other trainers often have, which
/// then need only a manifest, not a re-export. The runtime assembles the same feature
/// vector either way and hands each block to its input.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(untagged)]
pub enum FeaturesInput {
    /// One input holding every block.
    One(String),
    /// One input per block, in `controller.features` order.
    PerBlock(Vec<String>),
}

impl FeaturesInput {
    /// The input names (one, or one per block).
    pub fn names(&self) -> &[String] {
        match self {
            FeaturesInput::One(n) => std::slice::from_ref(n),
            FeaturesInput::PerBlock(v) => v,
        }
    }
}

/// `[controller.context]` (format 3): the per-tick share of the controller, computed once
/// a tick instead of in each of its steps (the latent's part of the LSTM's input products).
/// Its graph takes the controller's `features_input` `[1, F]` — the tick's features with the
/// blocks that change between steps (`prev_joint`, `joint_index`) zeroed, so it cannot
/// depend on them; with per-block inputs, only the inputs of the tick-constant blocks, in
/// `features` order — and returns `output` `[1, size]`, which every step of the tick then
/// takes as its input of the same name.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContextSpec {
    /// ONNX file name inside the bundle.
    pub file: String,
    /// Name of the context graph's output and of the step graph's input that takes it.
    pub output: String,
    /// Its length: shape `[1, size]` (1..=65536).
    pub size: usize,
}

/// How the raw `sigma` output becomes a standard deviation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SigmaActivation {
    /// `sigma = exp(raw)`, as in the paper.
    Exp,
    /// `sigma = ln(1 + exp(raw))`, as in the roboinstruct-2 code.
    Softplus,
}

/// `[mdn]`: the mixture-density head.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MdnSpec {
    /// Number of mixture components (1..=[`MAX_COMPONENTS`]).
    pub components: usize,
    /// Activation applied to the raw `sigma` output.
    pub sigma_activation: SigmaActivation,
    /// The paper's sampling bias b (0 = unbiased, 10 = most probable point); 1 worked best.
    pub default_bias: f32,
}

/// `[control]`: control-loop settings.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlSpec {
    /// Control rate the model was trained at (the paper: 4 Hz).
    pub rate_hz: f32,
}

/// Model joint value `y` → servo pulse: `pulse_us = pulse_offset + pulse_scale * y`
/// (roboinstruct-2: `2000·y`, gripper `2400 − 1400·y`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointSpec {
    /// Joint name (unique within the manifest).
    pub name: String,
    /// Pulse width in µs at `y = 0`.
    pub pulse_offset: f32,
    /// µs of pulse per unit of `y` (finite, non-zero).
    pub pulse_scale: f32,
}

impl JointSpec {
    /// Model value `y` → pulse width in µs.
    pub fn to_pulse(&self, y: f32) -> f32 {
        self.pulse_offset + self.pulse_scale * y
    }
    /// Pulse width in µs → model value `y`.
    pub fn from_pulse(&self, pulse: f32) -> f32 {
        (pulse - self.pulse_offset) / self.pulse_scale
    }
}

/// Golden vectors: raw little-endian f32 in `file`; each tensor at `offset` (in floats).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoldenSpec {
    /// Golden file name inside the bundle.
    pub file: String,
    /// Maximum absolute error accepted when replaying them.
    pub tolerance: f32,
    /// The tensors stored in the file.
    pub tensors: Vec<GoldenTensor>,
    /// Format 2: an 8-bit RGB frame (a PNG in the bundle, listed in `[files]`) that
    /// `check` runs through the runtime's own preprocessing (crop, area average, channel
    /// order, mean/std) and feature assembly, against `raw.0.mean|mu|sigma_raw|alpha_logits`.
    #[serde(default)]
    pub raw_image: Option<String>,
    /// The task index of the raw case's first controller step.
    #[serde(default)]
    pub raw_task: Option<usize>,
}

/// One tensor in the golden file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoldenTensor {
    /// Tensor name (e.g. `encoder.0.input`, `step.0.<port name>`).
    pub name: String,
    /// Start in the file, in floats (not bytes).
    pub offset: usize,
    /// Tensor shape.
    pub shape: Vec<usize>,
}

impl GoldenTensor {
    /// Number of floats (the product of `shape`).
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }
    /// True if the tensor holds no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl Manifest {
    /// Parse `manifest.toml` text (no validation; see [`Manifest::validate`]).
    pub fn parse(text: &str) -> Result<Manifest, toml::de::Error> {
        toml::from_str(text)
    }

    /// Length of the controller's feature vector.
    pub fn feature_len(&self) -> usize {
        self.controller
            .features
            .iter()
            .map(|b| self.block_len(*b))
            .sum()
    }

    /// Each feature block with its range in the feature vector, in order.
    pub fn block_ranges(
        &self,
    ) -> impl Iterator<Item = (FeatureBlock, std::ops::Range<usize>)> + '_ {
        let mut at = 0;
        self.controller.features.iter().map(move |&b| {
            let r = at..at + self.block_len(b);
            at = r.end;
            (b, r)
        })
    }

    /// The step graph's feature inputs: each input's name and the range of the feature
    /// vector it takes, in input order (one covering all, or one per block).
    pub fn feature_inputs(&self) -> Vec<(&str, std::ops::Range<usize>)> {
        match &self.controller.features_input {
            FeaturesInput::One(n) => vec![(n.as_str(), 0..self.feature_len())],
            FeaturesInput::PerBlock(names) => names
                .iter()
                .zip(self.block_ranges())
                .map(|(n, (_, r))| (n.as_str(), r))
                .collect(),
        }
    }

    /// Values in one feature block.
    pub fn block_len(&self, b: FeatureBlock) -> usize {
        match b {
            FeatureBlock::Latent => self.encoder.latent_size,
            FeatureBlock::Task => self.tasks.len(),
            FeatureBlock::Pose => self.joints.len(),
            FeatureBlock::PrevJoint => 1,
            FeatureBlock::JointIndex => self.joints.len(),
        }
    }
}

mod validate;
