//! Bundle signatures: ed25519 over the exact bytes of `manifest.toml`.
//!
//! # Operator's manual
//! The manifest lists the sha256 of every other file, so signing it signs the bundle.
//!
//! 1. Once, on a trusted workstation: `armpilot keygen --out ~/.armpilot/release.key`.
//!    It writes the secret key (64 hex digits, mode 0600; keep it off the robots) and
//!    `release.key.pub`, and prints the public key.
//! 2. Put the public key in each robot's board config:
//!    `[store] trusted_keys = ["<64 hex digits>"]` (several keys may be listed, e.g. for
//!    a key rotation).
//! 3. Sign each bundle before shipping it:
//!    `armpilot sign --key ~/.armpilot/release.key models/mine`. This checks the bundle's
//!    hashes and writes `models/mine/manifest.sig` (128 hex digits: a detached
//!    signature; 64 raw bytes are accepted too).
//!
//! When `trusted_keys` is empty, signatures are not required and not checked. When it is
//! not, `armpilot install` refuses a bundle without `manifest.sig` and one whose signature
//! does not verify (strict ed25519 verification) with any listed key. Editing
//! `manifest.toml` after signing invalidates the signature.

use super::StoreError;
use super::fsio::write_atomic;
pub use crate::model::sign::SIGNATURE_FILE;
use crate::model::sign::{decode_hex_or_raw, verify};
use ed25519_dalek::{Signer, SigningKey};
use std::io::Read;
use std::path::{Path, PathBuf};

fn key_err(path: &Path, what: impl Into<String>) -> StoreError {
    StoreError::Key {
        path: path.to_path_buf(),
        what: what.into(),
    }
}

/// Make a key pair: the secret (hex seed) at `out`, the public key (hex) at `out.pub`.
/// Refuses to overwrite an existing key. Returns the public key, hex.
pub fn keygen(out: &Path) -> Result<String, StoreError> {
    if out.exists() {
        return Err(key_err(out, "already exists; refusing to overwrite a key"));
    }
    let mut seed = [0u8; 32];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut seed))
        .map_err(|e| key_err(out, format!("cannot read /dev/urandom: {e}")))?;
    let key = SigningKey::from_bytes(&seed);
    seed.fill(0);
    let public = hex::encode(key.verifying_key().as_bytes());
    write_atomic(
        out,
        format!("{}\n", hex::encode(key.to_bytes())).as_bytes(),
        0o600,
    )?;
    write_atomic(&pub_path(out), format!("{public}\n").as_bytes(), 0o644)?;
    Ok(public)
}

fn pub_path(key: &Path) -> PathBuf {
    let mut s = key.as_os_str().to_owned();
    s.push(".pub");
    PathBuf::from(s)
}

/// Read a secret key file: 64 hex digits (what `keygen` writes) or 32 raw bytes.
pub fn read_secret_key(path: &Path) -> Result<SigningKey, StoreError> {
    let bytes = std::fs::read(path).map_err(|e| key_err(path, format!("cannot read: {e}")))?;
    let seed: [u8; 32] = match decode_hex_or_raw(&bytes, 32) {
        Some(v) => v.try_into().unwrap_or([0; 32]),
        None => {
            return Err(key_err(
                path,
                format!(
                    "expected 64 hex digits or 32 raw bytes, got {} bytes",
                    bytes.len()
                ),
            ));
        }
    };
    Ok(SigningKey::from_bytes(&seed))
}

/// `armpilot sign`: check the bundle's hashes, then write `manifest.sig` (hex) next to
/// its manifest. Returns the public key that verifies it, hex.
pub fn sign_bundle(key_file: &Path, bundle_dir: &Path) -> Result<String, StoreError> {
    let key = read_secret_key(key_file)?;
    let label = bundle_dir.display().to_string();
    super::verify_bundle_dir(bundle_dir, &label)?;
    let path = bundle_dir.join("manifest.toml");
    let manifest = std::fs::read(&path).map_err(super::fsio::io_err("read", &path))?;
    let sig = key.sign(&manifest);
    write_atomic(
        &bundle_dir.join(SIGNATURE_FILE),
        format!("{}\n", hex::encode(sig.to_bytes())).as_bytes(),
        0o644,
    )?;
    Ok(hex::encode(key.verifying_key().as_bytes()))
}

/// Check the signature of the bundle in `dir` (named `label` in errors) against `trusted`.
/// `Ok(Some(key))`: verified by `key`; `Ok(None)`: no keys configured (not checked).
pub fn check(dir: &Path, label: &str, trusted: &[String]) -> Result<Option<String>, StoreError> {
    verify(dir, trusted).map_err(|source| StoreError::Signature {
        bundle: label.into(),
        source,
    })
}
