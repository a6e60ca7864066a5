//! `manifest.toml`: the contract between the trainer (PyTorch, `tools/`) and this runtime.
//!
//! Parsed with `deny_unknown_fields` and checked once by [`Manifest::validate`]; every
//! later stage (loading the ONNX files, sampling, the board compatibility check) relies
//! on what is checked here. See README "Bundle format" for an annotated example.

use serde::Deserialize;
use std::collections::BTreeMap;

/// Format version this runtime reads.
pub const FORMAT_VERSION: u32 = 1;
/// Upper bounds of the fixed-size buffers in the policy (checked at load).
pub const MAX_JOINTS: usize = 8;
pub const MAX_TASKS: usize = 8;
pub const MAX_COMPONENTS: usize = 64;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format_version: u32,
    pub model: ModelInfo,
    pub image: ImageSpec,
    pub encoder: EncoderSpec,
    pub controller: ControllerSpec,
    pub mdn: MdnSpec,
    pub control: ControlSpec,
    /// Task names, in one-hot order.
    pub tasks: Vec<String>,
    /// Joints in prediction order (the paper: base, shoulder, elbow, wrist, wrist_rotate, gripper).
    pub joints: Vec<JointSpec>,
    /// sha256 (lower-case hex) of every other file in the bundle, by file name.
    pub files: BTreeMap<String, String>,
    pub golden: Option<GoldenSpec>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelInfo {
    pub name: String,
    pub version: String,
    #[serde(default)]
    pub description: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ChannelOrder {
    Rgb,
    Bgr,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    Nchw,
}

/// Input image: `value = (pixel / 255 - mean[c]) / std[c]`, after cropping the source
/// frame to `crop` (fractions `[x0, y0, x1, y1]` of the raw frame) and resizing.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageSpec {
    pub width: usize,
    pub height: usize,
    pub channel_order: ChannelOrder,
    pub layout: Layout,
    pub mean: [f32; 3],
    pub std: [f32; 3],
    #[serde(default = "full_crop")]
    pub crop: [f32; 4],
}

fn full_crop() -> [f32; 4] {
    [0.0, 0.0, 1.0, 1.0]
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderSpec {
    pub file: String,
    /// Name of the single input, shape `[1, 3, height, width]`.
    pub input: String,
    /// Name of output 0, the latent mean, shape `[1, latent_size]`.
    pub output: String,
    pub latent_size: usize,
}

/// A block of the controller's feature vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureBlock {
    /// The encoder's latent (latent_size values).
    Latent,
    /// Task one-hot (tasks.len() values).
    Task,
    /// The previously sampled joint value (1 value; 0 before the first joint of the first tick).
    PrevJoint,
    /// One-hot of the joint being predicted (joints.len() values).
    JointIndex,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateSpec {
    pub input: String,
    pub output: String,
    pub size: usize,
}

/// One controller step. Inputs, in this order: `features_input` `[1, F]`, then each
/// `state[i].input` `[1, size]`. Outputs, in this order: `mu`, `sigma`, `alpha` (each
/// `[1, mdn.components]`), then each `state[i].output`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSpec {
    pub file: String,
    pub features_input: String,
    /// Feature blocks, concatenated in this order.
    pub features: Vec<FeatureBlock>,
    pub state: Vec<StateSpec>,
    pub mu: String,
    pub sigma: String,
    pub alpha: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SigmaActivation {
    /// `sigma = exp(raw)`, as in the paper.
    Exp,
    /// `sigma = ln(1 + exp(raw))`, as in the roboinstruct-2 code.
    Softplus,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MdnSpec {
    pub components: usize,
    pub sigma_activation: SigmaActivation,
    /// The paper's sampling bias b (0 = unbiased, 10 = most probable point); 1 worked best.
    pub default_bias: f32,
}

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
    pub name: String,
    pub pulse_offset: f32,
    pub pulse_scale: f32,
}

impl JointSpec {
    pub fn to_pulse(&self, y: f32) -> f32 {
        self.pulse_offset + self.pulse_scale * y
    }
    pub fn from_pulse(&self, pulse: f32) -> f32 {
        (pulse - self.pulse_offset) / self.pulse_scale
    }
}

/// Golden vectors: raw little-endian f32 in `file`; each tensor at `offset` (in floats).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoldenSpec {
    pub file: String,
    /// Maximum absolute error accepted when replaying them.
    pub tolerance: f32,
    pub tensors: Vec<GoldenTensor>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoldenTensor {
    pub name: String,
    pub offset: usize,
    pub shape: Vec<usize>,
}

impl GoldenTensor {
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A manifest field that fails validation: `field` is the dotted TOML path.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    pub field: String,
    pub expected: String,
}

fn check(ok: bool, field: &str, expected: impl Into<String>) -> Result<(), FieldError> {
    if ok {
        Ok(())
    } else {
        Err(FieldError {
            field: field.to_string(),
            expected: expected.into(),
        })
    }
}

impl Manifest {
    pub fn parse(text: &str) -> Result<Manifest, toml::de::Error> {
        toml::from_str(text)
    }

    /// Length of the controller's feature vector.
    pub fn feature_len(&self) -> usize {
        self.controller
            .features
            .iter()
            .map(|b| match b {
                FeatureBlock::Latent => self.encoder.latent_size,
                FeatureBlock::Task => self.tasks.len(),
                FeatureBlock::PrevJoint => 1,
                FeatureBlock::JointIndex => self.joints.len(),
            })
            .sum()
    }

    /// Every check that needs nothing but the manifest itself.
    pub fn validate(&self) -> Result<(), FieldError> {
        check(
            self.format_version == FORMAT_VERSION,
            "format_version",
            format!(
                "{FORMAT_VERSION} (this runtime reads format {FORMAT_VERSION}, the bundle says {})",
                self.format_version
            ),
        )?;
        check(
            !self.model.name.is_empty(),
            "model.name",
            "a non-empty name",
        )?;
        check(
            !self.model.version.is_empty(),
            "model.version",
            "a non-empty version",
        )?;
        let im = &self.image;
        check(
            (8..=1024).contains(&im.width),
            "image.width",
            "8..=1024 pixels",
        )?;
        check(
            (8..=1024).contains(&im.height),
            "image.height",
            "8..=1024 pixels",
        )?;
        check(
            im.std.iter().all(|s| s.is_finite() && *s > 0.0),
            "image.std",
            "three finite values > 0",
        )?;
        check(
            im.mean.iter().all(|m| m.is_finite()),
            "image.mean",
            "three finite values",
        )?;
        let [x0, y0, x1, y1] = im.crop;
        check(
            (0.0..1.0).contains(&x0)
                && (0.0..1.0).contains(&y0)
                && x1 > x0
                && y1 > y0
                && x1 <= 1.0
                && y1 <= 1.0,
            "image.crop",
            "[x0, y0, x1, y1] fractions with 0 <= x0 < x1 <= 1 and 0 <= y0 < y1 <= 1",
        )?;
        check(
            (1..=4096).contains(&self.encoder.latent_size),
            "encoder.latent_size",
            "1..=4096",
        )?;
        check(
            !self.tasks.is_empty() && self.tasks.len() <= MAX_TASKS,
            "tasks",
            format!("1..={MAX_TASKS} task names"),
        )?;
        check(
            !self.joints.is_empty() && self.joints.len() <= MAX_JOINTS,
            "joints",
            format!("1..={MAX_JOINTS} joints"),
        )?;
        for (i, j) in self.joints.iter().enumerate() {
            let field = format!("joints[{i}].pulse_scale");
            check(
                j.pulse_scale.is_finite() && j.pulse_scale != 0.0,
                &field,
                "a finite, non-zero scale",
            )?;
            check(
                j.pulse_offset.is_finite(),
                &format!("joints[{i}].pulse_offset"),
                "a finite offset",
            )?;
            for k in 0..i {
                check(
                    self.joints[k].name != j.name,
                    &format!("joints[{i}].name"),
                    "a name not used by another joint",
                )?;
            }
        }
        let c = &self.controller;
        check(
            !c.features.is_empty(),
            "controller.features",
            "at least one feature block",
        )?;
        for (i, b) in c.features.iter().enumerate() {
            check(
                !c.features[..i].contains(b),
                &format!("controller.features[{i}]"),
                "each block at most once",
            )?;
        }
        check(
            c.features.contains(&FeatureBlock::Latent),
            "controller.features",
            "a list containing \"latent\" (the controller must see the camera)",
        )?;
        for (i, s) in c.state.iter().enumerate() {
            check(
                (1..=4096).contains(&s.size),
                &format!("controller.state[{i}].size"),
                "1..=4096",
            )?;
        }
        check(
            (1..=MAX_COMPONENTS).contains(&self.mdn.components),
            "mdn.components",
            format!("1..={MAX_COMPONENTS}"),
        )?;
        check(
            self.mdn.default_bias.is_finite() && (0.0..=10.0).contains(&self.mdn.default_bias),
            "mdn.default_bias",
            "a bias b in 0..=10",
        )?;
        check(
            self.control.rate_hz.is_finite()
                && self.control.rate_hz > 0.0
                && self.control.rate_hz <= 100.0,
            "control.rate_hz",
            "a rate in (0, 100] Hz",
        )?;
        for f in [&self.encoder.file, &self.controller.file] {
            check(
                self.files.contains_key(f),
                "files",
                format!("a sha256 entry for \"{f}\""),
            )?;
        }
        for (name, h) in &self.files {
            check(
                h.len() == 64 && h.bytes().all(|b| b.is_ascii_hexdigit()),
                &format!("files.\"{name}\""),
                "a 64-digit hex sha256",
            )?;
            check(
                !name.contains('/')
                    && !name.contains('\\')
                    && name != ".."
                    && name != "."
                    && name != "manifest.toml",
                &format!("files.\"{name}\""),
                "a plain file name inside the bundle directory",
            )?;
        }
        if let Some(g) = &self.golden {
            check(
                self.files.contains_key(&g.file),
                "files",
                format!("a sha256 entry for \"{}\"", g.file),
            )?;
            check(
                g.tolerance.is_finite() && g.tolerance > 0.0,
                "golden.tolerance",
                "a finite value > 0",
            )?;
            for (i, t) in g.tensors.iter().enumerate() {
                let n = t.shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
                check(
                    n.is_some_and(|n| n <= 1 << 28),
                    &format!("golden.tensors[{i}].shape"),
                    "a shape of at most 2^28 values",
                )?;
            }
        }
        Ok(())
    }
}
