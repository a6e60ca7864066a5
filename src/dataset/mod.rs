//! Demonstration datasets: the one episode format `armpilot record` writes, the trainer
//! in `tools/` reads, and the flight recorder shares.
//!
//! # On disk
//! ```text
//! DIR/
//!   dataset.json            what every episode shares (Meta): format version, fps, image
//!                           size and crop, joints with their pulse mapping and limits, task
//!                           names in one-hot order, the board config's sha256, armpilot's
//!                           version
//!   .lock                   flock(2) while a recorder appends
//!   episodes/
//!     000000/               one finished episode
//!       episode.json        EpisodeMeta: task, steps, duration, outcome, source, seed
//!       steps.csv           one row per step (below)
//!       frames.mjpg         the steps' images, concatenated JPEG files (an MJPEG stream:
//!                           `ffmpeg -f mjpeg -i frames.mjpg` plays it)
//!     .recording-000001/    an episode being recorded (never read; removed on the next
//!                           append, a crash's leftover)
//! ```
//! `steps.csv` columns: `step, t_s` (monotonic seconds since the episode started), `task`
//! (1-based, as the buttons), `flags` ([`flags`]: episode start, operator-marked success
//! or failure, a deliberately disturbed command), `frame_offset, frame_len` (the step's JPEG in `frames.mjpg`), then
//! `pulse_<joint>` (µs, commanded after the safety stage) and `y_<joint>` (the same as model
//! values, `y = (pulse − pulse_offset) / pulse_scale`), joints in `dataset.json` order.
//! Images are the network's view: 128×128 (the dataset's size) RGB after the crop and the
//! area-averaging resize, before normalisation.
//!
//! # Why JPEG
//! The camera's picture is noisy: PNG of a 128×128 frame is ~22 KB, JPEG at quality 90
//! ~4 KB, encoded in well under a millisecond (`armpilot bench --sim` measures both; the
//! goal is 8 KB and 1 ms a frame). roboinstruct-2 stored JPEG (quality 80) too. The
//! network is trained on the decoded JPEG; quality 90 keeps the error to a few code values.
//!
//! # Crash safety and counts
//! An episode is written into `episodes/.recording-NNNNNN/`, its files fsynced, then
//! renamed to `episodes/NNNNNN/` and the directory fsynced: a crash, SIGKILL or power cut
//! loses the episode being recorded, never a finished one. The episode count is the number
//! of finished episode directories (no counter to get wrong); a new episode takes the
//! next number after the highest; discarding the last one removes it, so re-recording
//! takes its number again. Appending checks that the dataset's metadata matches the
//! recorder's (same joints, tasks, image and rate), naming the first field that differs.

mod check;
mod meta;
mod writer;

pub use check::{DatasetInfo, EpisodeData, StepRow, TaskInfo, check, info, read_episode};
pub use meta::{EpisodeMeta, ImageMeta, JointMeta, Meta, OBJECT_KINDS, ObjectPlace, Outcome};
pub use writer::{EpisodeWriter, Step};

use std::fs::File;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The metadata file's name.
pub const META_FILE: &str = "dataset.json";
/// The `format` every dataset's metadata names.
pub const FORMAT: &str = "armpilot-dataset";
/// The format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// The JPEG quality of the stored images.
pub const JPEG_QUALITY: u8 = 90;

/// Bits of a step's `flags`.
pub mod flags {
    /// The first step of an episode.
    pub const START: u8 = 1;
    /// The operator (or the simulator's judge) marked the episode a success.
    pub const SUCCESS: u8 = 2;
    /// The operator (or the judge) marked the episode a failure.
    pub const FAILURE: u8 = 4;
    /// The command was deliberately pushed off the demonstrator's (`record --sim
    /// --perturb-us`, DART): a trainer takes the step's picture and pose as inputs but not
    /// its command as a target.
    pub const PERTURBED: u8 = 8;
}

/// What can go wrong with a dataset; every variant names the file and what was expected.
#[derive(Debug, Error)]
pub enum DatasetError {
    /// A file or directory could not be read or written.
    #[error("dataset {path}: {what}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A metadata file does not parse or holds a value out of range.
    #[error("dataset {path}: {what}")]
    Meta {
        /// The file.
        path: PathBuf,
        /// The field and what it must be.
        what: String,
    },
    /// Appending to a dataset recorded with different settings.
    #[error(
        "dataset {path}: {field} is {theirs} there but {ours} here: record into a new directory (or use the same board, model and rate)"
    )]
    Mismatch {
        /// The dataset's `dataset.json`.
        path: PathBuf,
        /// The field that differs.
        field: &'static str,
        /// The dataset's value.
        theirs: String,
        /// The recorder's value.
        ours: String,
    },
    /// Another recorder holds the dataset.
    #[error(
        "dataset {path}: another recorder is appending to it (lock held); wait or record elsewhere"
    )]
    Busy {
        /// The lock file.
        path: PathBuf,
    },
    /// A step that does not fit the dataset (wrong number of joints, image size).
    #[error("dataset episode {path}: step {step}: {what}")]
    Step {
        /// The episode's directory.
        path: PathBuf,
        /// The step's number.
        step: usize,
        /// What is wrong.
        what: String,
    },
    /// A JPEG could not be encoded.
    #[error("dataset episode {path}: step {step}: encoding the image: {source}")]
    Encode {
        /// The episode's directory.
        path: PathBuf,
        /// The step's number.
        step: usize,
        /// The encoder's error.
        #[source]
        source: image::ImageError,
    },
    /// `dataset check` found a problem: the episode, the step and what.
    #[error("dataset episode {episode}: step {step}: {what}")]
    Invalid {
        /// The episode's directory.
        episode: PathBuf,
        /// The step (0 for the episode's own files).
        step: usize,
        /// What is wrong.
        what: String,
    },
}

pub(crate) fn io_err(
    path: &Path,
    what: &'static str,
) -> impl FnOnce(std::io::Error) -> DatasetError {
    let path = path.to_path_buf();
    move |source| DatasetError::Io { path, what, source }
}

/// A dataset directory opened for appending (holds its lock) or for reading.
#[derive(Debug)]
pub struct Dataset {
    dir: PathBuf,
    meta: Meta,
    _lock: Option<File>,
}

impl Dataset {
    /// Open `dir` to append episodes, creating it with `meta` if it has no dataset yet.
    /// An existing dataset must have been recorded with the same settings
    /// ([`DatasetError::Mismatch`]); leftovers of a crashed recording are removed.
    pub fn create_or_append(dir: &Path, meta: Meta) -> Result<Dataset, DatasetError> {
        meta.validate(&dir.join(META_FILE))?;
        let episodes = dir.join("episodes");
        std::fs::create_dir_all(&episodes).map_err(io_err(&episodes, "creating"))?;
        let lock = lock(dir)?;
        let path = dir.join(META_FILE);
        let meta = if path.exists() {
            let theirs = Meta::read(&path)?;
            theirs.same_recording_as(&meta, &path)?;
            theirs
        } else {
            meta.write(&path)?;
            writer::fsync_dir(dir)?;
            meta
        };
        for e in std::fs::read_dir(&episodes).map_err(io_err(&episodes, "listing"))? {
            let e = e.map_err(io_err(&episodes, "listing"))?;
            if e.file_name().to_string_lossy().starts_with(".recording-") {
                let p = e.path();
                log::warn!("dataset {}: removing an unfinished episode", p.display());
                std::fs::remove_dir_all(&p).map_err(io_err(&p, "removing"))?;
            }
        }
        Ok(Dataset {
            dir: dir.to_path_buf(),
            meta,
            _lock: Some(lock),
        })
    }

    /// Open `dir` for reading.
    pub fn open(dir: &Path) -> Result<Dataset, DatasetError> {
        let meta = Meta::read(&dir.join(META_FILE))?;
        Ok(Dataset {
            dir: dir.to_path_buf(),
            meta,
            _lock: None,
        })
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
    /// What every episode shares.
    pub fn meta(&self) -> &Meta {
        &self.meta
    }

    /// The finished episodes' numbers, in order.
    pub fn episodes(&self) -> Result<Vec<u32>, DatasetError> {
        let dir = self.dir.join("episodes");
        let mut out = Vec::new();
        if !dir.exists() {
            return Ok(out);
        }
        for e in std::fs::read_dir(&dir).map_err(io_err(&dir, "listing"))? {
            let e = e.map_err(io_err(&dir, "listing"))?;
            let name = e.file_name();
            let name = name.to_string_lossy();
            if name.len() == 6
                && let Ok(n) = name.parse::<u32>()
            {
                out.push(n);
            }
        }
        out.sort_unstable();
        Ok(out)
    }

    /// The directory of episode `n`.
    pub fn episode_dir(&self, n: u32) -> PathBuf {
        self.dir.join("episodes").join(format!("{n:06}"))
    }

    /// The number the next episode takes: one after the highest.
    pub fn next_index(&self) -> Result<u32, DatasetError> {
        Ok(self.episodes()?.last().map_or(0, |n| n + 1))
    }

    /// Start recording episode `index` of `task` (1-based); `source` says who drove
    /// (`teleop`, `sim-scripted`, `flight-recorder`), `seed` the simulator's trial.
    pub fn begin(
        &self,
        index: u32,
        task: u8,
        source: &str,
        seed: Option<u64>,
    ) -> Result<EpisodeWriter, DatasetError> {
        EpisodeWriter::begin(self, index, task, source, seed)
    }

    /// Remove the last finished episode (a failed take to be re-recorded); its number.
    pub fn discard_last(&self) -> Result<Option<u32>, DatasetError> {
        let Some(n) = self.episodes()?.last().copied() else {
            return Ok(None);
        };
        let dir = self.episode_dir(n);
        // Renamed away first: a crash mid-removal leaves a hidden leftover, not half an
        // episode under a counted name.
        let gone = self
            .dir
            .join("episodes")
            .join(format!(".recording-{n:06}-discarded"));
        std::fs::rename(&dir, &gone).map_err(io_err(&dir, "discarding"))?;
        writer::fsync_dir(&self.dir.join("episodes"))?;
        std::fs::remove_dir_all(&gone).map_err(io_err(&gone, "removing"))?;
        Ok(Some(n))
    }
}

/// Free bytes on the filesystem that holds `dir` (or its nearest existing parent).
pub fn free_bytes(dir: &Path) -> std::io::Result<u64> {
    let mut p = dir.to_path_buf();
    while !p.exists() && p.pop() {}
    if p.as_os_str().is_empty() || !p.exists() {
        p = PathBuf::from(".");
    }
    let c = std::ffi::CString::new(p.as_os_str().as_encoded_bytes())
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidInput, "NUL in path"))?;
    // SAFETY: statvfs writes into the zeroed struct we pass; the path is NUL-terminated.
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statvfs(c.as_ptr(), &mut s) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(s.f_bavail as u64 * s.f_frsize as u64)
}

/// Set the outcome of the last finished episode (the operator marks after the take).
impl Dataset {
    /// Mark the last finished episode `outcome`; its number.
    pub fn mark_last(&self, outcome: Outcome) -> Result<Option<u32>, DatasetError> {
        let Some(n) = self.episodes()?.last().copied() else {
            return Ok(None);
        };
        let path = self.episode_dir(n).join("episode.json");
        let text = std::fs::read_to_string(&path).map_err(io_err(&path, "reading"))?;
        let mut m: EpisodeMeta = serde_json::from_str(&text).map_err(|e| DatasetError::Meta {
            path: path.clone(),
            what: format!("does not parse: {e}"),
        })?;
        m.outcome = outcome;
        let text = serde_json::to_string_pretty(&m).expect("episode metadata serialises");
        writer::write_atomic(&path, text.as_bytes())?;
        Ok(Some(n))
    }
}

fn lock(dir: &Path) -> Result<File, DatasetError> {
    use std::os::fd::AsRawFd;
    let path = dir.join(".lock");
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(io_err(&path, "opening the lock"))?;
    // SAFETY: flock on a descriptor we own; no memory is passed.
    if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        return Err(DatasetError::Busy { path });
    }
    Ok(f)
}

#[cfg(test)]
mod tests;
