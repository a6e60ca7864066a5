//! Model bundles: the trained networks as the runtime receives them.
//!
//! A bundle is a directory: `manifest.toml` (the contract, [`manifest`]), `encoder.onnx`,
//! `controller.onnx`, and golden vectors. [`Bundle::open`] parses and validates the
//! manifest, checks the sha256 of every listed file, loads both ONNX files with tract with
//! every input shape fixed, checks every name, shape and dtype against the manifest, and
//! optimises once. [`Bundle::check_golden`] replays the golden vectors.
//!
//! [`verify_files`] is the one reading of a bundle directory (the manifest, then every
//! listed file: present, a regular file — symlinks and special files are refused — and
//! its sha256); the store and [`Bundle::open`] both use it. [`sign`] checks a bundle's
//! signature, [`image`] is the image contract (frame → network input).
//!
//! Errors name the file and the manifest field, and say what was expected; opening a bad
//! bundle never panics and never changes anything on disk.
//!
//! # Layer
//! The model layer (this module and `crate::policy`) knows no device, board config or
//! button: it reads bundles and frames (`crate::frame`) and computes. `tests/layering.rs`
//! keeps it so.

pub mod budget;
pub(crate) mod controller;
pub(crate) mod encoder;
pub mod golden;
pub mod hash;
pub mod image;
pub mod manifest;
pub(crate) mod net;
pub mod sign;

pub use controller::{Controller, MdnParams};
pub use encoder::Encoder;
pub use golden::GoldenReport;
pub use manifest::{FieldError, Manifest};

use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why a bundle cannot be opened, checked or run.
#[derive(Debug, Error)]
pub enum BundleError {
    /// A file (the manifest, a listed file, the golden file) cannot be read.
    #[error("bundle {path}: missing or unreadable: {what}")]
    Missing {
        /// The file's path.
        path: String,
        /// The I/O error.
        what: String,
    },
    /// `manifest.toml` is not valid TOML for a manifest.
    #[error("bundle {path}: {source}")]
    Parse {
        /// Path of `manifest.toml`.
        path: String,
        /// The TOML error.
        source: Box<toml::de::Error>,
    },
    /// A manifest field is missing or has a value that fails validation.
    #[error("bundle {path} {source}")]
    Field {
        /// Path of `manifest.toml`.
        path: String,
        /// The field and what it should be.
        source: FieldError,
    },
    /// A listed file is a symlink or other non-regular file.
    #[error("bundle file {file} is {what}, expected a regular file")]
    NotAFile {
        /// The file's path.
        file: String,
        /// What it is instead ("a symlink", "not a regular file").
        what: &'static str,
    },
    /// A listed file's sha256 differs from the manifest's.
    #[error(
        "bundle file {file}: sha256 is {got}, manifest.toml [files] says {expected} (corrupt or partly copied; copy the bundle again)"
    )]
    Hash {
        /// The file's path.
        file: String,
        /// Hex sha256 from `[files]`.
        expected: String,
        /// Hex sha256 of the file on disk.
        got: String,
    },
    /// tract cannot load or prepare an ONNX file.
    #[error("bundle file {file}: not a loadable ONNX model: {what}")]
    Onnx {
        /// The ONNX file's path.
        file: String,
        /// tract's message.
        what: String,
    },
    /// An ONNX model's inputs or outputs do not match the manifest.
    #[error("bundle file {file}: {field}: manifest.toml expects {expected}, the ONNX has {got}")]
    Contract {
        /// The ONNX file's path.
        file: String,
        /// What disagrees (e.g. `encoder input 0`).
        field: String,
        /// What the manifest says.
        expected: String,
        /// What the ONNX model has.
        got: String,
    },
    /// The golden file, or one tensor of it, is malformed or missing.
    #[error("bundle file {file}: golden tensor {tensor}: {what}")]
    Golden {
        /// The golden file's path.
        file: String,
        /// The tensor's name (`-` for the whole file).
        tensor: String,
        /// What is wrong.
        what: String,
    },
    /// A golden-vector replay is off by more than the tolerance.
    #[error(
        "bundle {path}: golden vectors differ: {what} max abs error {error:e} > tolerance {tolerance:e}"
    )]
    Mismatch {
        /// The bundle directory.
        path: String,
        /// The output group that differs (e.g. "encoder mean").
        what: String,
        /// Its max abs error (infinite if lengths differ or a value is NaN).
        error: f32,
        /// The manifest's `golden.tolerance`.
        tolerance: f32,
    },
    /// Running a model failed (tract error or wrong input/output length).
    #[error("model {file}: inference failed: {what}")]
    Run {
        /// The ONNX file's path.
        file: String,
        /// What failed.
        what: String,
    },
    /// The models' worker threads could not be started or are out of range.
    #[error(
        "cannot run the models on {threads} threads: {what} (control.model_threads in the \
         board config, --threads on the command line; 1 runs them on the calling thread)"
    )]
    Threads {
        /// The thread count asked for.
        threads: usize,
        /// Why not.
        what: String,
    },
}

/// The most worker threads [`Bundle::set_threads`] accepts.
pub const MAX_MODEL_THREADS: usize = 64;

/// A loaded, validated bundle: the manifest and both models, ready to run.
#[derive(Debug)]
pub struct Bundle {
    dir: PathBuf,
    manifest: Manifest,
    /// The loaded encoder.
    pub encoder: Encoder,
    /// The loaded controller.
    pub controller: Controller,
}

impl Bundle {
    /// Open and fully validate the bundle in `dir` (see the module docs).
    pub fn open(dir: &Path) -> Result<Bundle, BundleError> {
        let manifest = verify_files(dir)?;
        Bundle::load(dir, manifest)
    }

    /// Load both models of a bundle whose files [`verify_files`] has checked, within the
    /// default tensor budget ([`budget::DEFAULT_MAX_TENSOR_BYTES`]).
    pub fn load(dir: &Path, manifest: Manifest) -> Result<Bundle, BundleError> {
        Bundle::load_within(dir, manifest, budget::DEFAULT_MAX_TENSOR_BYTES)
    }

    /// [`Bundle::load`] with `max_tensor_bytes` per tensor (the board's
    /// `store.max_tensor_mib`): a model declaring or folding a larger tensor is refused
    /// before tract materialises it (see [`budget`]).
    pub fn load_within(
        dir: &Path,
        manifest: Manifest,
        max_tensor_bytes: u64,
    ) -> Result<Bundle, BundleError> {
        let encoder = Encoder::load(dir, &manifest, max_tensor_bytes)?;
        let controller = Controller::load(dir, &manifest, max_tensor_bytes)?;
        Ok(Bundle {
            dir: dir.to_path_buf(),
            manifest,
            encoder,
            controller,
        })
    }

    /// Run both models' large matrix products on a pool of `threads` worker threads
    /// (the calling thread waits for them; small products stay on it); 1, the default
    /// after loading, runs everything on the calling thread. The outputs are bit for bit those
    /// of one thread: tract splits a product into output tiles, each summed by one
    /// thread in the same order (`tests/model_threads.rs` checks the golden vectors and
    /// a sampled episode at 1, 2 and 3 threads).
    pub fn set_threads(&mut self, threads: usize) -> Result<(), BundleError> {
        let t = net::Threads::new(threads)?;
        self.encoder.set_threads(t.clone());
        self.controller.set_threads(t);
        Ok(())
    }

    /// The thread count set by [`Bundle::set_threads`] (1 unless changed).
    pub fn threads(&self) -> usize {
        self.encoder.threads()
    }

    /// The directory the bundle was loaded from.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
    /// The bundle's validated manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Replay the golden vectors; an error if any output is off by more than the tolerance.
    pub fn check_golden(&mut self) -> Result<GoldenReport, BundleError> {
        let report = golden::replay(self)?;
        if let Some((what, _, err)) = report
            .rows
            .iter()
            .find(|r| r.2.is_nan() || r.2 > report.tolerance)
        {
            return Err(BundleError::Mismatch {
                path: self.dir.display().to_string(),
                what: what.clone(),
                error: *err,
                tolerance: report.tolerance,
            });
        }
        Ok(report)
    }
}

/// The largest `manifest.toml` read (a real one is a few KiB).
pub const MAX_MANIFEST_BYTES: u64 = 1 << 20;

/// Parse and validate `dir/manifest.toml` (no ONNX loading). Only a regular file of at
/// most [`MAX_MANIFEST_BYTES`] is opened.
pub fn read_manifest(dir: &Path) -> Result<Manifest, BundleError> {
    let path = dir.join("manifest.toml");
    let p = path.display().to_string();
    // Only a regular file of sane size is opened: a FIFO would block the open or the read
    // forever, a symlink to /dev/zero would never end.
    match std::fs::symlink_metadata(&path) {
        Ok(md) if !md.file_type().is_file() => {
            return Err(BundleError::Missing {
                path: p,
                what: "not a regular file (a symlink, FIFO or device), expected a regular file"
                    .into(),
            });
        }
        Ok(md) if md.len() > MAX_MANIFEST_BYTES => {
            return Err(BundleError::Missing {
                path: p,
                what: format!(
                    "{} bytes, expected a manifest of at most {MAX_MANIFEST_BYTES} bytes",
                    md.len()
                ),
            });
        }
        _ => {}
    }
    let text = std::fs::read_to_string(&path).map_err(|e| BundleError::Missing {
        path: p.clone(),
        what: e.to_string(),
    })?;
    let m = Manifest::parse(&text).map_err(|e| BundleError::Parse {
        path: p.clone(),
        source: Box::new(e),
    })?;
    m.validate()
        .map_err(|source| BundleError::Field { path: p, source })?;
    Ok(m)
}

/// The manifest, and every file it lists: present, a regular file (not a symlink, FIFO or
/// device), with the sha256 the manifest gives.
pub fn verify_files(dir: &Path) -> Result<Manifest, BundleError> {
    let m = read_manifest(dir)?;
    for (name, expected) in &m.files {
        let path = dir.join(name);
        let file = path.display().to_string();
        match std::fs::symlink_metadata(&path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(BundleError::Missing {
                    path: file,
                    what: "listed in manifest.toml [files] but not in the bundle (truncated or partly copied?)"
                        .into(),
                });
            }
            Err(e) => {
                return Err(BundleError::Missing {
                    path: file,
                    what: e.to_string(),
                });
            }
            Ok(md) if !md.file_type().is_file() => {
                let what = if md.file_type().is_symlink() {
                    "a symlink"
                } else {
                    "not a regular file"
                };
                return Err(BundleError::NotAFile { file, what });
            }
            Ok(_) => {}
        }
        let got = hash::sha256_file(&path).map_err(|e| BundleError::Missing {
            path: file.clone(),
            what: e.to_string(),
        })?;
        if !got.eq_ignore_ascii_case(expected) {
            return Err(BundleError::Hash {
                file,
                expected: expected.clone(),
                got,
            });
        }
    }
    Ok(m)
}
