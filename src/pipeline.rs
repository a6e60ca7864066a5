//! The one way a bundle becomes something the arm can run: [`prepare`].
//!
//! `armpilot run` (at start), live reload (off the control thread) and `armpilot install`
//! all call [`prepare`], so a bundle is held to the same checks whichever way it arrives:
//!
//! 1. the manifest is parsed and validated, and every listed file is checked — present,
//!    a regular file (symlinks, FIFOs and devices are refused), with its sha256
//!    (`model::verify_files`);
//! 2. the signature, when the board lists `store.trusted_keys` and the bundle's
//!    [`Origin`] requires one (a bundle from the store or the board config does; one the
//!    operator names with `--bundle`, and the packaged default, do not);
//! 3. both ONNX files loaded by tract with every shape fixed and checked, set to the
//!    board's `control.model_threads`, then the golden vectors replayed (format 2 bundles
//!    also from a raw 8-bit frame through our own preprocessing and feature assembly:
//!    `policy::raw_golden`);
//! 4. the fit to this board (`board::fit`);
//! 5. the preprocessor for this camera (crop, size), the joint map, the policy with the
//!    board's bias and seed, and one untimed warm-up tick — so nothing of this is paid on
//!    the control thread.
//!
//! The result, a [`Pipeline`], is one value: the runtime owns it and a reload swaps it
//! whole. Errors say which step refused the bundle and keep the cause as their source.

use crate::board::BoardConfig;
use crate::board::fit::{self, CompatError};
use crate::camera::FrameBuf;
use crate::model::image::{ImageError, Preprocessor};
use crate::model::manifest::MAX_JOINTS;
use crate::model::sign::{self, SignatureError};
use crate::model::{Bundle, BundleError, GoldenReport};
use crate::policy::{Policy, PolicyError};
use std::path::{Path, PathBuf};
use std::time::Duration;
use thiserror::Error;

/// Where a bundle comes from: this decides whether its signature is checked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Origin {
    /// Named by the operator on the command line (`--bundle`): their own choice.
    CommandLine,
    /// The store (`current`, a reload, an install, a rollback target).
    Store,
    /// `control.bundle` in the board config.
    BoardConfig,
    /// The default bundle packaged with the binary.
    Packaged,
}

impl Origin {
    /// Bundles from the store or the board config must carry a trusted signature when
    /// the board lists keys; the operator's own `--bundle` and the packaged default need not.
    pub fn requires_signature(self) -> bool {
        matches!(self, Origin::Store | Origin::BoardConfig)
    }

    /// How the log names it.
    pub fn describe(self) -> &'static str {
        match self {
            Origin::CommandLine => "--bundle",
            Origin::Store => "store current",
            Origin::BoardConfig => "control.bundle",
            Origin::Packaged => "packaged default",
        }
    }
}

/// Why [`prepare`] refused a bundle: the step, with the cause as its source.
#[derive(Debug, Error)]
pub enum PrepareError {
    /// The manifest, or a listed file (missing, not a regular file, wrong sha256).
    #[error(transparent)]
    Files(BundleError),
    /// An ONNX model, or its contract with the manifest.
    #[error("loading the models failed: {0}")]
    Load(#[source] BundleError),
    /// The signature (only when keys are configured and the origin requires one).
    #[error("manifest.sig: {0}")]
    Signature(#[from] SignatureError),
    /// The golden vectors do not replay within the tolerance.
    #[error("the golden-vector check failed: {0}")]
    Golden(#[source] BundleError),
    /// The bundle does not fit this board.
    #[error("the bundle does not fit this robot: {0}")]
    Fit(#[from] CompatError),
    /// The image contract cannot be built for this camera.
    #[error(transparent)]
    Image(#[from] ImageError),
    /// The warm-up tick failed (a model that cannot run, or samples that are not finite).
    #[error("the warm-up tick failed: {0}")]
    WarmUp(#[from] PolicyError),
}

/// Why a policy tick outside the runtime's loop ([`Pipeline::command`]) failed.
#[derive(Debug, Error)]
pub enum TickError {
    /// The camera frame could not be made the network's input.
    #[error(transparent)]
    Image(#[from] ImageError),
    /// The models failed, or their samples were not finite.
    #[error(transparent)]
    Policy(#[from] PolicyError),
}

/// Settings resolved from the board config and the manifest.
#[derive(Debug, Clone)]
pub struct LoopSettings {
    /// Tick period (the board's `control.rate_hz`, else the model's).
    pub period: Duration,
    /// Frames older than this are not acted on.
    pub max_frame_age: Duration,
    /// A task stops by itself after this long.
    pub task_time_limit: Duration,
    /// Period of the latency summary in the log.
    pub stats_interval: Duration,
    /// Sampling bias b (the board's, else the model's default).
    pub bias: f32,
    /// Seed of the sampler's RNG.
    pub seed: u64,
}

impl LoopSettings {
    /// The board's `[control]` and `[camera]` over the bundle's defaults.
    pub fn resolve(board: &BoardConfig, bundle: &Bundle) -> LoopSettings {
        let m = bundle.manifest();
        let c = &board.control;
        let rate = c.rate_hz.unwrap_or(m.control.rate_hz);
        LoopSettings {
            period: Duration::from_secs_f32(1.0 / rate),
            max_frame_age: Duration::from_millis(board.camera.max_age_ms),
            task_time_limit: Duration::from_secs_f32(c.task_time_limit_s),
            stats_interval: Duration::from_secs_f32(c.stats_interval_s),
            bias: c.bias.unwrap_or(m.mdn.default_bias),
            seed: c.seed,
        }
    }
}

/// Model joint j drives board joint `board[j]`; the manifest maps its value to a pulse.
#[derive(Debug, Clone, Copy)]
pub(crate) struct JointMap {
    pub(crate) n: usize,
    pub(crate) board: [usize; MAX_JOINTS],
    pub(crate) offset: [f32; MAX_JOINTS],
    pub(crate) scale: [f32; MAX_JOINTS],
}

impl JointMap {
    fn new(board: &BoardConfig, bundle: &Bundle) -> JointMap {
        let m = bundle.manifest();
        let mut map = JointMap {
            n: m.joints.len(),
            board: [0; MAX_JOINTS],
            offset: [0.0; MAX_JOINTS],
            scale: [0.0; MAX_JOINTS],
        };
        for (j, spec) in m.joints.iter().enumerate() {
            // fit::check has made sure every model joint is a board joint.
            map.board[j] = board.arm.joint_index(&spec.name).unwrap_or(j);
            map.offset[j] = spec.pulse_offset;
            map.scale[j] = spec.pulse_scale;
        }
        map
    }

    /// The pulses of model values `y` (model joint order) written into `out` (board order)
    /// through the manifest's mapping; board joints the model does not drive are left as
    /// they are.
    pub(crate) fn pulses_into(&self, y: &[f32], out: &mut [f32]) {
        for (j, v) in y.iter().enumerate().take(self.n) {
            if let Some(o) = out.get_mut(self.board[j]) {
                *o = self.offset[j] + self.scale[j] * v;
            }
        }
    }

    /// The model values of board pulses (`pulses` in board order): the inverse of the
    /// manifest's mapping, what a `pose` feature block takes.
    pub(crate) fn pose_of(&self, pulses: &[u16], out: &mut [f32; MAX_JOINTS]) {
        for (j, o) in out.iter_mut().enumerate().take(self.n) {
            let p = pulses.get(self.board[j]).map_or(0.0, |&p| f32::from(p));
            *o = if self.scale[j] != 0.0 {
                (p - self.offset[j]) / self.scale[j]
            } else {
                0.0
            };
        }
    }
}

/// A bundle made ready for this board: everything the loop needs, built and warmed up.
#[derive(Debug)]
pub struct Pipeline {
    dir: PathBuf,
    origin: Origin,
    settings: LoopSettings,
    pub(crate) policy: Policy,
    pub(crate) map: JointMap,
    pub(crate) pre: Preprocessor,
    /// The network input, written by `pre` each acting tick.
    pub(crate) image: Vec<f32>,
    golden: GoldenReport,
    signed_by: Option<String>,
}

impl Pipeline {
    /// The bundle directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
    /// Where it came from.
    pub fn origin(&self) -> Origin {
        self.origin
    }
    /// The loop settings it resolved with the board.
    pub fn settings(&self) -> &LoopSettings {
        &self.settings
    }
    /// The policy (bundle, sampler).
    pub fn policy(&self) -> &Policy {
        &self.policy
    }
    /// The golden replay's result.
    pub fn golden(&self) -> &GoldenReport {
        &self.golden
    }
    /// The trusted key that verified the signature, when one was checked.
    pub fn signed_by(&self) -> Option<&str> {
        self.signed_by.as_deref()
    }
    /// The preprocessor for this board's camera.
    pub fn preprocessor(&self) -> &Preprocessor {
        &self.pre
    }

    /// Start an episode of `task` (0-based): the LSTM's state cleared, the task block set.
    pub fn reset(&mut self, task: usize) -> Result<(), PolicyError> {
        self.policy.reset(task)
    }

    /// One policy tick outside the runtime's loop (the recorders' takeovers), as the
    /// runtime's tick does it: `frame` preprocessed, the pose block set from `commanded`
    /// (the pulses last commanded, board order), the encoder and the joint steps sampled
    /// with the bias, and the pulses written into `desired` (board order) through the
    /// manifest's mapping — board joints the model does not drive hold `commanded`.
    pub fn command(
        &mut self,
        frame: &FrameBuf,
        commanded: &[u16],
        desired: &mut [f32],
    ) -> Result<(), TickError> {
        self.pre.run(frame, &mut self.image)?;
        if self.policy.wants_pose() {
            let mut pose = [0.0f32; MAX_JOINTS];
            self.map.pose_of(commanded, &mut pose);
            self.policy.set_pose(&pose);
        }
        let mut y = [0.0f32; MAX_JOINTS];
        self.policy.tick(&self.image, &mut y)?;
        for (d, &p) in desired.iter_mut().zip(commanded) {
            *d = f32::from(p);
        }
        self.map.pulses_into(&y, desired);
        Ok(())
    }
}

/// The raw-image golden case (format 2, `policy::raw_golden`) added to `report`;
/// a row over the tolerance refuses the bundle.
pub fn with_raw_case(
    policy: &mut Policy,
    mut report: GoldenReport,
    dir: &Path,
) -> Result<GoldenReport, PrepareError> {
    let rows = match crate::policy::raw_golden::replay_raw(policy) {
        Ok(Some(rows)) => rows,
        Ok(None) => return Ok(report),
        Err(PolicyError::Model(e)) => return Err(PrepareError::Golden(e)),
        Err(e) => return Err(PrepareError::WarmUp(e)),
    };
    for (what, err) in rows {
        report.rows.push((what.to_string(), 1, err));
        if err.is_nan() || err > report.tolerance {
            return Err(PrepareError::Golden(BundleError::Mismatch {
                path: dir.display().to_string(),
                what: format!(
                    "{what} (the manifest's channel_order, mean/std, crop or controller.features \
                     differ from what the network was exported with)"
                ),
                error: err,
                tolerance: report.tolerance,
            }));
        }
    }
    Ok(report)
}

/// Open the bundle in `dir` for this board (see the module docs for every step).
pub fn prepare(board: &BoardConfig, dir: &Path, origin: Origin) -> Result<Pipeline, PrepareError> {
    let manifest = crate::model::verify_files(dir).map_err(PrepareError::Files)?;
    let signed_by = if origin.requires_signature() {
        sign::verify(dir, &board.store.trusted_keys)?
    } else {
        None
    };
    let mut bundle = Bundle::load_within(dir, manifest, board.store.max_tensor_bytes())
        .map_err(PrepareError::Load)?;
    // Before the golden replay, so the vectors are checked at the board's thread count.
    bundle
        .set_threads(board.control.model_threads)
        .map_err(PrepareError::Load)?;
    let golden = bundle.check_golden().map_err(PrepareError::Golden)?;
    fit::check(bundle.manifest(), board)?;
    let c = &board.camera;
    let pre = Preprocessor::new(&bundle.manifest().image, c.crop, c.width, c.height)?;
    let settings = LoopSettings::resolve(board, &bundle);
    let map = JointMap::new(board, &bundle);
    let mut policy = Policy::new(bundle, settings.bias, settings.seed);
    let golden = with_raw_case(&mut policy, golden, dir)?;
    let image = vec![0.0; policy.image_len()];
    // A few untimed ticks, so the first real tick is not the slowest (and a model that
    // cannot run is refused here, not on the control thread).
    let mut y = [0.0; MAX_JOINTS];
    policy.reset(0)?;
    for _ in 0..3 {
        policy.tick(&image, &mut y)?;
    }
    policy.clear();
    Ok(Pipeline {
        dir: dir.to_path_buf(),
        origin,
        settings,
        policy,
        map,
        pre,
        image,
        golden,
        signed_by,
    })
}
