//! Reading and verifying a bundle directory in the store: the model layer's one
//! [`verify_files`](crate::model::verify_files), with the bundle named by its label.

use super::StoreError;
use crate::model::{self, Manifest};
use std::path::Path;

/// Parse and validate `dir/manifest.toml`; `label` names the bundle in errors.
pub fn read_manifest(dir: &Path, label: &str) -> Result<Manifest, StoreError> {
    model::read_manifest(dir).map_err(|source| StoreError::Bundle {
        bundle: label.into(),
        source: Box::new(source),
    })
}

/// Check that every file in `dir`'s manifest is there, a regular file, with its sha256.
pub fn verify_bundle_dir(dir: &Path, label: &str) -> Result<Manifest, StoreError> {
    model::verify_files(dir).map_err(|source| StoreError::Bundle {
        bundle: label.into(),
        source: Box::new(source),
    })
}
