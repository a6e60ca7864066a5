//! Recording demonstrations into a [`crate::dataset`].
//!
//! - [`robot`]: teleoperation on the robot (a gamepad or the keyboard through the inverse
//!   kinematics, `crate::teleop`), the task buttons and the input's keys controlling the
//!   episodes; [`assist`] (`--assist BUNDLE`): a trained policy drives each episode and
//!   the operator takes over where it errs, their corrections the labels (HG-DAgger).
//! - `sim` (feature `sim`): the scripted demonstrators of the simulated tasks drive the arm at 30 Hz;
//!   each step's camera frame goes through the real preprocessing (crop, area-averaging
//!   resize: [`crate::model::image::Preprocessor::run_rgb`]) and is stored with the pulses
//!   the safety stage let through. Episodes run in parallel on all cores; each episode's
//!   content and number depend on the seed only.
//!
//! The image a step stores is the network's input before normalisation, at the size and
//! crop of the dataset ([`image_spec`]): the trainer reads exactly what the runtime's
//! preprocessing will give the network on the robot.

pub mod assist;
pub mod robot;
#[cfg(feature = "sim")]
pub mod sim;

use crate::board::BoardConfig;
use crate::dataset::{DatasetError, Meta};
use crate::model::image::ImageError;
use crate::model::manifest::{ChannelOrder, ImageSpec, Layout};
use thiserror::Error;

/// The paper's five tasks in one-hot order (the default task list of a recording).
pub const PAPER_TASKS: [&str; 5] = [
    "pick_place",
    "push_plate",
    "push_box",
    "close_pliers",
    "towel_rub",
];

/// The stored image's side, pixels (the paper's 128×128).
pub const IMAGE_SIDE: u32 = 128;

/// Why a recording stopped.
#[derive(Debug, Error)]
pub enum RecordError {
    /// The dataset could not be opened or written.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The simulated episode failed to run.
    #[cfg(feature = "sim")]
    #[error(transparent)]
    Eval(#[from] crate::eval::EvalError),
    /// The camera frame could not be preprocessed.
    #[error(transparent)]
    Image(#[from] ImageError),
    /// The operator's input device failed.
    #[error(transparent)]
    Teleop(#[from] crate::teleop::TeleopError),
    /// The camera failed.
    #[error(transparent)]
    Camera(#[from] crate::camera::CameraError),
    /// The arm (its servo controller) failed.
    #[error(transparent)]
    Servo(#[from] crate::servo::ServoError),
    /// `--assist`: the policy could not start an episode or decide (its frame, its models
    /// or its samples).
    #[error("the assisting policy: {0}")]
    Assist(#[from] crate::pipeline::TickError),
}

/// The preprocessing of a recording: the dataset's size, the board's `camera.crop` (or
/// the whole frame), RGB, no normalisation (`run_rgb` ignores mean and std).
pub fn image_spec(board: &BoardConfig) -> ImageSpec {
    ImageSpec {
        width: IMAGE_SIDE as usize,
        height: IMAGE_SIDE as usize,
        channel_order: ChannelOrder::Rgb,
        layout: Layout::Nchw,
        mean: [0.0; 3],
        std: [1.0; 3],
        crop: board.camera.crop.unwrap_or([0.0, 0.0, 1.0, 1.0]),
    }
}

/// The dataset metadata for recording `tasks` on `board` at `fps`; `board_sha256` is the
/// sha256 of the board config's text.
pub fn dataset_meta(board: &BoardConfig, tasks: &[&str], fps: f32, board_sha256: String) -> Meta {
    let spec = image_spec(board);
    Meta::new(
        &board.arm,
        tasks,
        fps,
        (spec.width as u32, spec.height as u32),
        (board.camera.width, board.camera.height),
        spec.crop,
        board_sha256,
    )
}
