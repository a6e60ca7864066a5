//! What can go wrong in the store, each error naming the file or field and what was expected.

use std::io;
use std::path::PathBuf;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum StoreError {
    #[error("{op} {path}: {source}")]
    Io {
        op: &'static str,
        path: PathBuf,
        source: io::Error,
    },

    #[error("bundle {bundle}: manifest.toml: {what}")]
    Manifest { bundle: String, what: String },

    #[error("bundle {bundle}: manifest.toml field {field}: expected {expected}")]
    ManifestField {
        bundle: String,
        field: String,
        expected: String,
    },

    #[error(
        "bundle {bundle}: file {file} is listed in manifest.toml [files] but missing from the bundle{hint}"
    )]
    MissingFile {
        bundle: String,
        file: String,
        hint: &'static str,
    },

    #[error(
        "bundle {bundle}: file {file}: sha256 is {actual}, but manifest.toml [files] says {expected} \
         (corrupted in transfer, or edited after export?)"
    )]
    HashMismatch {
        bundle: String,
        file: String,
        expected: String,
        actual: String,
    },

    #[error("bundle {bundle}: {file} is {what}, expected a regular file")]
    NotAFile {
        bundle: String,
        file: String,
        what: &'static str,
    },

    #[error("archive {archive}: {what}")]
    Archive { archive: String, what: String },

    #[error("bundle {bundle}: manifest.sig: {what}")]
    Signature { bundle: String, what: String },

    /// Loading the ONNX files, their shapes, or the golden-vector replay failed.
    #[error("bundle {bundle}: {stage} failed: {what}")]
    Model {
        bundle: String,
        stage: &'static str,
        what: String,
    },

    #[error("bundle {bundle} does not fit this robot (board config {config}): {what}")]
    Compat {
        bundle: String,
        config: String,
        what: String,
    },

    #[error("store {root}: {what}")]
    State { root: PathBuf, what: String },

    #[error("key file {path}: {what}")]
    Key { path: PathBuf, what: String },
}
