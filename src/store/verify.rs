//! Reading and verifying a bundle directory: its manifest and the sha256 of every file.

use super::StoreError;
use super::fsio::io_err;
use crate::model::Manifest;
use crate::model::hash::sha256_file;
use std::fs;
use std::path::Path;

/// Parse and validate `dir/manifest.toml`; `label` names the bundle in errors.
pub fn read_manifest(dir: &Path, label: &str) -> Result<Manifest, StoreError> {
    let path = dir.join("manifest.toml");
    let text = match fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(StoreError::Manifest {
                bundle: label.into(),
                what: "missing (is this a bundle directory?)".into(),
            });
        }
        Err(e) => {
            return Err(StoreError::Io {
                op: "read",
                path,
                source: e,
            });
        }
    };
    let m = Manifest::parse(&text).map_err(|e| StoreError::Manifest {
        bundle: label.into(),
        what: e.to_string(),
    })?;
    m.validate().map_err(|e| StoreError::ManifestField {
        bundle: label.into(),
        field: e.field,
        expected: e.expected,
    })?;
    Ok(m)
}

/// Check that every file in `dir`'s manifest is there, a regular file, with its sha256.
pub fn verify_bundle_dir(dir: &Path, label: &str) -> Result<Manifest, StoreError> {
    let m = read_manifest(dir, label)?;
    for (file, expected) in &m.files {
        let path = dir.join(file);
        match fs::symlink_metadata(&path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(StoreError::MissingFile {
                    bundle: label.into(),
                    file: file.clone(),
                    hint: "",
                });
            }
            Err(e) => {
                return Err(StoreError::Io {
                    op: "stat",
                    path,
                    source: e,
                });
            }
            Ok(md) if !md.file_type().is_file() => {
                let what = if md.file_type().is_symlink() {
                    "a symlink"
                } else {
                    "not a regular file"
                };
                return Err(StoreError::NotAFile {
                    bundle: label.into(),
                    file: file.clone(),
                    what,
                });
            }
            Ok(_) => {}
        }
        let actual = sha256_file(&path).map_err(io_err("read", &path))?;
        if !actual.eq_ignore_ascii_case(expected) {
            return Err(StoreError::HashMismatch {
                bundle: label.into(),
                file: file.clone(),
                expected: expected.clone(),
                actual,
            });
        }
    }
    Ok(m)
}
