//! `dataset.json` and `episode.json`: what they hold and how they are checked.

use super::{DatasetError, FORMAT, FORMAT_VERSION, io_err};
use crate::servo::ArmConfig;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The images' size and where they came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageMeta {
    /// Stored image width, pixels (the network's input width).
    pub width: u32,
    /// Stored image height, pixels.
    pub height: u32,
    /// The crop of the camera frame, `[x0, y0, x1, y1]` fractions.
    pub crop: [f32; 4],
    /// The camera frame's width, pixels.
    pub source_width: u32,
    /// The camera frame's height, pixels.
    pub source_height: u32,
    /// `jpeg` (the only encoding of format version 1).
    pub encoding: String,
    /// JPEG quality, 1..=100.
    pub quality: u8,
}

/// One joint: its servo, limits and model-value mapping.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointMeta {
    /// The joint's name (the board's and the model's).
    pub name: String,
    /// SSC-32U channel.
    pub channel: u8,
    /// Lowest pulse allowed, µs.
    pub min_us: u16,
    /// Pulse of the joint's zero pose, µs.
    pub centre_us: u16,
    /// Highest pulse allowed, µs.
    pub max_us: u16,
    /// Home pulse, µs.
    pub home_us: u16,
    /// `pulse = pulse_offset + pulse_scale · y`.
    pub pulse_offset: f32,
    /// `pulse = pulse_offset + pulse_scale · y` (never 0).
    pub pulse_scale: f32,
}

/// `dataset.json`: what every episode of the dataset shares.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Meta {
    /// Always [`FORMAT`].
    pub format: String,
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Steps per second the recorder aimed for.
    pub fps: f32,
    /// The stored images.
    pub image: ImageMeta,
    /// The joints, in the order of the step columns.
    pub joints: Vec<JointMeta>,
    /// Task names in one-hot order (task k of the steps is `tasks[k - 1]`).
    pub tasks: Vec<String>,
    /// sha256 of the board config the dataset was recorded with.
    pub board_config_sha256: String,
    /// armpilot's version that created the dataset.
    pub armpilot_version: String,
}

/// The standard model-value mapping (roboinstruct-2's): `y = pulse / 2000`, the gripper
/// `y = (2400 − pulse) / 1400`. The default bundle uses the same.
pub fn standard_mapping(joint: &str) -> (f32, f32) {
    if joint == "gripper" {
        (2400.0, -1400.0)
    } else {
        (0.0, 2000.0)
    }
}

impl Meta {
    /// The metadata for recording on `arm` at `fps` with `tasks`: the stored image
    /// `size`, the camera's `source` size and `crop`, the standard mapping
    /// ([`standard_mapping`]).
    pub fn new(
        arm: &ArmConfig,
        tasks: &[&str],
        fps: f32,
        size: (u32, u32),
        source: (u32, u32),
        crop: [f32; 4],
        board_config_sha256: String,
    ) -> Meta {
        Meta {
            format: FORMAT.into(),
            format_version: FORMAT_VERSION,
            fps,
            image: ImageMeta {
                width: size.0,
                height: size.1,
                crop,
                source_width: source.0,
                source_height: source.1,
                encoding: "jpeg".into(),
                quality: super::JPEG_QUALITY,
            },
            joints: arm
                .joints
                .iter()
                .map(|j| {
                    let (pulse_offset, pulse_scale) = standard_mapping(&j.name);
                    JointMeta {
                        name: j.name.clone(),
                        channel: j.channel,
                        min_us: j.min_us,
                        centre_us: j.centre_us,
                        max_us: j.max_us,
                        home_us: j.home_us,
                        pulse_offset,
                        pulse_scale,
                    }
                })
                .collect(),
            tasks: tasks.iter().map(|t| t.to_string()).collect(),
            board_config_sha256,
            armpilot_version: env!("CARGO_PKG_VERSION").into(),
        }
    }

    /// Read and check `path`.
    pub fn read(path: &Path) -> Result<Meta, DatasetError> {
        let text = std::fs::read_to_string(path).map_err(io_err(path, "reading"))?;
        let m: Meta = serde_json::from_str(&text).map_err(|e| DatasetError::Meta {
            path: path.to_path_buf(),
            what: format!("not a dataset.json of format version {FORMAT_VERSION}: {e}"),
        })?;
        m.validate(path)?;
        Ok(m)
    }

    /// Write to `path` (temporary file, fsync, rename).
    pub fn write(&self, path: &Path) -> Result<(), DatasetError> {
        let text = serde_json::to_string_pretty(self).expect("metadata serialises");
        super::writer::write_atomic(path, text.as_bytes())
    }

    /// Every field in range; the error names the field.
    pub fn validate(&self, path: &Path) -> Result<(), DatasetError> {
        let bad = |what: String| {
            Err(DatasetError::Meta {
                path: path.to_path_buf(),
                what,
            })
        };
        if self.format != FORMAT {
            return bad(format!("format is {:?}: expected {FORMAT:?}", self.format));
        }
        if self.format_version != FORMAT_VERSION {
            return bad(format!(
                "format_version {}: this armpilot reads version {FORMAT_VERSION}",
                self.format_version
            ));
        }
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= 1000.0) {
            return bad(format!("fps {}: expected (0, 1000]", self.fps));
        }
        let im = &self.image;
        if !(1..=1024).contains(&im.width) || !(1..=1024).contains(&im.height) {
            return bad(format!(
                "image {}x{}: expected 1..=1024 pixels a side",
                im.width, im.height
            ));
        }
        if im.encoding != "jpeg" || !(1..=100).contains(&im.quality) {
            return bad(format!(
                "image.encoding {:?} quality {}: expected \"jpeg\", 1..=100",
                im.encoding, im.quality
            ));
        }
        if !crate::frame::crop_is_valid(im.crop) {
            return bad(format!(
                "image.crop {:?}: expected 0 <= x0 < x1 <= 1, 0 <= y0 < y1 <= 1",
                im.crop
            ));
        }
        if self.joints.is_empty() || self.joints.len() > crate::servo::MAX_ARM_JOINTS {
            return bad(format!(
                "joints: {} given, expected 1..=8",
                self.joints.len()
            ));
        }
        for (i, j) in self.joints.iter().enumerate() {
            if j.name.is_empty()
                || !j
                    .name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_')
            {
                return bad(format!(
                    "joints[{i}].name {:?}: expected [A-Za-z0-9_]+",
                    j.name
                ));
            }
            if !(j.min_us <= j.home_us && j.home_us <= j.max_us && j.min_us < j.max_us) {
                return bad(format!(
                    "joints[{i}] ({}): expected min_us <= home_us <= max_us",
                    j.name
                ));
            }
            if !(j.pulse_offset.is_finite() && j.pulse_scale.is_finite() && j.pulse_scale != 0.0) {
                return bad(format!(
                    "joints[{i}] ({}): pulse_offset/pulse_scale must be finite, scale non-zero",
                    j.name
                ));
            }
        }
        if self.tasks.is_empty() || self.tasks.len() > 9 {
            return bad(format!("tasks: {} given, expected 1..=9", self.tasks.len()));
        }
        Ok(())
    }

    /// `ours` records the same way as this dataset: the first field that differs.
    pub fn same_recording_as(&self, ours: &Meta, path: &Path) -> Result<(), DatasetError> {
        let differ = |field: &'static str, theirs: String, ours: String| {
            Err(DatasetError::Mismatch {
                path: path.to_path_buf(),
                field,
                theirs,
                ours,
            })
        };
        if self.fps != ours.fps {
            return differ("fps", self.fps.to_string(), ours.fps.to_string());
        }
        if self.image != ours.image {
            return differ(
                "image",
                format!("{:?}", self.image),
                format!("{:?}", ours.image),
            );
        }
        if self.joints != ours.joints {
            return differ(
                "joints",
                format!("{:?}", self.joints),
                format!("{:?}", ours.joints),
            );
        }
        if self.tasks != ours.tasks {
            return differ("tasks", self.tasks.join(","), ours.tasks.join(","));
        }
        Ok(())
    }

    /// `y` of joint `j` for `pulse`.
    pub fn y_of(&self, j: usize, pulse: f32) -> f32 {
        let m = &self.joints[j];
        (pulse - m.pulse_offset) / m.pulse_scale
    }
}

/// How an episode ended, as the operator (or the simulator's judge) marked it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    /// Marked a success.
    Success,
    /// Marked a failure.
    Failure,
    /// Not marked.
    Unmarked,
}

/// `episode.json`: one finished episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeMeta {
    /// The episode's number (its directory's name).
    pub index: u32,
    /// The task, 1-based.
    pub task: u8,
    /// The task's name.
    pub task_name: String,
    /// Steps (rows of `steps.csv`, frames of `frames.mjpg`).
    pub steps: u32,
    /// Seconds from the first step to the last.
    pub duration_s: f64,
    /// The operator's mark.
    pub outcome: Outcome,
    /// Who drove the arm: `teleop`, `sim-scripted`, `flight-recorder`.
    pub source: String,
    /// The simulator's trial seed, if simulated.
    pub seed: Option<u64>,
    /// When recording started, seconds since the Unix epoch (wall clock, for people).
    pub started_unix_s: f64,
    /// Where each object stood when the episode started, then the tape marks the task
    /// aims at (the simulator's trials; empty, and left out of the file, on the robot,
    /// where nothing measures it). What a training-only head or a probe can be scored
    /// against: the pictures should say it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub objects: Vec<ObjectPlace>,
}

/// The kinds an [`ObjectPlace`] may name (`dataset check` refuses others).
pub const OBJECT_KINDS: [&str; 7] = [
    "wrap",
    "plate",
    "block",
    "towel",
    "pliers",
    "tape-circle",
    "tape-rect",
];

/// One object's place on the table at an episode's start, in the arm's frame (the base
/// at the origin, `x` straight ahead, `y` to the left, mm).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectPlace {
    /// What it is: `wrap`, `plate`, `block`, `towel`, `pliers`, or a tape mark on the
    /// table, `tape-circle` or `tape-rect`.
    pub kind: String,
    /// Its centre (the pliers: their hinge), mm.
    pub at_mm: [f32; 2],
    /// Its rotation about the vertical, degrees, counter-clockwise from `x`.
    pub yaw_deg: f32,
}
