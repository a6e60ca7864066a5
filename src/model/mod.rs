//! Model bundles: the trained networks as the runtime receives them.
//!
//! A bundle is a directory: `manifest.toml` (the contract, [`manifest`]), `encoder.onnx`,
//! `controller.onnx`, and golden vectors. [`Bundle::open`] parses and validates the
//! manifest, checks the sha256 of every listed file, loads both ONNX files with tract with
//! every input shape fixed, checks every name, shape and dtype against the manifest, and
//! optimises once. [`Bundle::check_golden`] replays the golden vectors.
//!
//! Errors name the file and the manifest field, and say what was expected; opening a bad
//! bundle never panics and never changes anything on disk.

pub mod compat;
pub mod controller;
pub mod encoder;
pub mod golden;
pub mod hash;
pub mod manifest;
pub mod net;

pub use controller::{Controller, MdnParams};
pub use encoder::Encoder;
pub use golden::GoldenReport;
pub use manifest::Manifest;

use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum BundleError {
    #[error("bundle {path}: missing or unreadable: {what}")]
    Missing { path: String, what: String },
    #[error("bundle {path}: {source}")]
    Parse {
        path: String,
        source: Box<toml::de::Error>,
    },
    #[error("bundle {path}: field {field}: expected {expected}")]
    Field {
        path: String,
        field: String,
        expected: String,
    },
    #[error(
        "bundle file {file}: sha256 is {got}, manifest.toml [files] says {expected} (corrupt or partly copied; copy the bundle again)"
    )]
    Hash {
        file: String,
        expected: String,
        got: String,
    },
    #[error("bundle file {file}: not a loadable ONNX model: {what}")]
    Onnx { file: String, what: String },
    #[error("bundle file {file}: {field}: manifest.toml expects {expected}, the ONNX has {got}")]
    Contract {
        file: String,
        field: String,
        expected: String,
        got: String,
    },
    #[error("bundle file {file}: golden tensor {tensor}: {what}")]
    Golden {
        file: String,
        tensor: String,
        what: String,
    },
    #[error(
        "bundle {path}: golden vectors differ: {what} max abs error {error:e} > tolerance {tolerance:e}"
    )]
    Mismatch {
        path: String,
        what: String,
        error: f32,
        tolerance: f32,
    },
    #[error("model {file}: inference failed: {what}")]
    Run { file: String, what: String },
}

/// A loaded, validated bundle: the manifest and both models, ready to run.
#[derive(Debug)]
pub struct Bundle {
    dir: PathBuf,
    manifest: Manifest,
    pub encoder: Encoder,
    pub controller: Controller,
}

impl Bundle {
    /// Open and fully validate the bundle in `dir` (see the module docs).
    pub fn open(dir: &Path) -> Result<Bundle, BundleError> {
        let manifest = read_manifest(dir)?;
        verify_hashes(dir, &manifest)?;
        let encoder = Encoder::load(dir, &manifest)?;
        let controller = Controller::load(dir, &manifest)?;
        Ok(Bundle {
            dir: dir.to_path_buf(),
            manifest,
            encoder,
            controller,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }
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

/// Parse and validate `dir/manifest.toml` (no ONNX loading).
pub fn read_manifest(dir: &Path) -> Result<Manifest, BundleError> {
    let path = dir.join("manifest.toml");
    let p = path.display().to_string();
    let text = std::fs::read_to_string(&path).map_err(|e| BundleError::Missing {
        path: p.clone(),
        what: e.to_string(),
    })?;
    let m = Manifest::parse(&text).map_err(|e| BundleError::Parse {
        path: p.clone(),
        source: Box::new(e),
    })?;
    m.validate().map_err(|e| BundleError::Field {
        path: p,
        field: e.field,
        expected: e.expected,
    })?;
    Ok(m)
}

/// Check the sha256 of every file listed in `[files]`.
pub fn verify_hashes(dir: &Path, m: &Manifest) -> Result<(), BundleError> {
    for (name, expected) in &m.files {
        let path = dir.join(name);
        let file = path.display().to_string();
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
    Ok(())
}
