//! What can go wrong in the store, each error naming the file or field and what was expected.

use std::io;
use std::path::PathBuf;
use thiserror::Error;

/// An error from the bundle store: install, activation, rollback, status or keys.
#[derive(Debug, Error)]
pub enum StoreError {
    /// A filesystem operation failed.
    #[error("{op} {path}: {source}")]
    Io {
        /// What was being done ("open", "fsync", "create directory", ...).
        op: &'static str,
        /// The file or directory it was done on.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },

    /// `manifest.toml` is missing or does not parse.
    #[error("bundle {bundle}: manifest.toml: {what}")]
    Manifest {
        /// The bundle, as named to the user.
        bundle: String,
        /// What is wrong with the manifest.
        what: String,
    },

    /// A field of `manifest.toml` has a value that is not allowed.
    #[error("bundle {bundle}: manifest.toml field {field}: expected {expected}")]
    ManifestField {
        /// The bundle, as named to the user.
        bundle: String,
        /// The offending field, e.g. `files."a/b"`.
        field: String,
        /// What the field should hold.
        expected: String,
    },

    /// A file listed in `[files]` is not in the bundle.
    #[error(
        "bundle {bundle}: file {file} is listed in manifest.toml [files] but missing from the bundle{hint}"
    )]
    MissingFile {
        /// The bundle, as named to the user.
        bundle: String,
        /// The missing file's name.
        file: String,
        /// Appended to the message (empty, or e.g. " (is the archive truncated?)").
        hint: &'static str,
    },

    /// A file's sha256 differs from the one in `[files]`.
    #[error(
        "bundle {bundle}: file {file}: sha256 is {actual}, but manifest.toml [files] says {expected} \
         (corrupted in transfer, or edited after export?)"
    )]
    HashMismatch {
        /// The bundle, as named to the user.
        bundle: String,
        /// The file whose hash differs.
        file: String,
        /// The sha256 (hex) that `manifest.toml` lists.
        expected: String,
        /// The sha256 (hex) of the file's bytes.
        actual: String,
    },

    /// A bundle file is a directory or other non-regular file.
    #[error("bundle {bundle}: {file} is {what}, expected a regular file")]
    NotAFile {
        /// The bundle, as named to the user.
        bundle: String,
        /// The file's name.
        file: String,
        /// What it is instead (e.g. "a directory").
        what: &'static str,
    },

    /// The store's disk is full (a write into the store failed with ENOSPC).
    #[error(
        "writing {path}: no space left on the store's disk: free some (`armpilot gc --keep 1` \
         removes old versions; `df -h` shows what is left) and install again"
    )]
    NoSpace {
        /// The file being written.
        path: PathBuf,
    },

    /// The tar archive is malformed, unsafe or over the size limit.
    #[error("archive {archive}: {what}")]
    Archive {
        /// The archive, as named to the user.
        archive: String,
        /// What is wrong with it.
        what: String,
    },

    /// The bundle's signature failed the check against `store.trusted_keys`.
    #[error("bundle {bundle}: manifest.sig: {source}")]
    Signature {
        /// The bundle, as named to the user.
        bundle: String,
        /// Why the signature check failed.
        source: crate::model::sign::SignatureError,
    },

    /// The bundle directory (manifest, files, hashes) as the model layer reads it.
    #[error("bundle {bundle}: {source}")]
    Bundle {
        /// The bundle, as named to the user.
        bundle: String,
        /// The model layer's error.
        source: Box<crate::model::BundleError>,
    },

    /// `pipeline::prepare` refused it: the models, golden vectors, signature or board fit.
    #[error("bundle {bundle} (board config {config}): {source}")]
    Prepare {
        /// The bundle, as named to the user.
        bundle: String,
        /// Path of the board config it was checked against.
        config: String,
        /// Why `pipeline::prepare` refused it.
        source: Box<crate::pipeline::PrepareError>,
    },

    /// The store cannot do what was asked (nothing installed, nothing to roll back to, `root`
    /// not a directory, unreadable `service-status.toml`, ...).
    #[error("store {root}: {what}")]
    State {
        /// The store's root directory.
        root: PathBuf,
        /// What is wrong.
        what: String,
    },

    /// A key file already exists (keygen), or cannot be read or parsed.
    #[error("key file {path}: {what}")]
    Key {
        /// The key file.
        path: PathBuf,
        /// What is wrong with it.
        what: String,
    },
}
