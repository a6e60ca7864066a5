//! Checking a bundle's signature: ed25519 over the exact bytes of `manifest.toml`.
//!
//! The manifest lists the sha256 of every other file, so a valid signature of it covers
//! the whole bundle. Making keys and signing are operator tools (`store::sign`); this is
//! the check every path that puts a bundle in front of the arm runs
//! (`pipeline::prepare`), when the board lists trusted keys.

use ed25519_dalek::{Signature, VerifyingKey};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The signature file in a bundle.
pub const SIGNATURE_FILE: &str = "manifest.sig";

/// Why a signature was refused (the message is shown after "manifest.sig: ").
#[derive(Debug, Error)]
pub enum SignatureError {
    /// Keys are configured but the bundle has no `manifest.sig`.
    #[error(
        "missing: the bundle is unsigned, but this robot only accepts bundles signed by one of the {keys} \
         key(s) in store.trusted_keys (sign it with `armpilot sign --key <secret key> <bundle dir>`)"
    )]
    Missing {
        /// How many keys the board trusts.
        keys: usize,
    },
    /// `manifest.sig` is not 64 raw bytes or 128 hex digits.
    #[error(
        "expected a detached ed25519 signature (64 raw bytes or 128 hex digits), got {len} bytes"
    )]
    Malformed {
        /// Its length in bytes.
        len: usize,
    },
    /// The bytes are not an ed25519 signature.
    #[error("not an ed25519 signature: {0}")]
    Invalid(#[source] ed25519_dalek::SignatureError),
    /// No trusted key verifies it.
    #[error(
        "does not verify with any of the {keys} key(s) in store.trusted_keys (signed with another key, \
         or manifest.toml changed after signing)"
    )]
    Untrusted {
        /// How many keys the board trusts.
        keys: usize,
    },
    /// `manifest.sig` or `manifest.toml` cannot be read.
    #[error("read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// `len` raw bytes, or `2 * len` hex digits surrounded by optional whitespace.
pub fn decode_hex_or_raw(bytes: &[u8], len: usize) -> Option<Vec<u8>> {
    if bytes.len() == len {
        return Some(bytes.to_vec());
    }
    let text = std::str::from_utf8(bytes).ok()?.trim();
    if text.len() != 2 * len {
        return None;
    }
    hex::decode(text).ok()
}

/// Check the signature of the bundle in `dir` against `trusted` (hex public keys).
/// `Ok(Some(key))`: verified by `key`; `Ok(None)`: no keys configured (not checked).
pub fn verify(dir: &Path, trusted: &[String]) -> Result<Option<String>, SignatureError> {
    let sig_path = dir.join(SIGNATURE_FILE);
    if trusted.is_empty() {
        if sig_path.exists() {
            log::info!(
                "bundle {}: has manifest.sig, but store.trusted_keys is empty: signature not checked",
                dir.display()
            );
        }
        return Ok(None);
    }
    let sig_bytes = match std::fs::read(&sig_path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(SignatureError::Missing {
                keys: trusted.len(),
            });
        }
        Err(source) => {
            return Err(SignatureError::Io {
                path: sig_path,
                source,
            });
        }
    };
    let raw = decode_hex_or_raw(&sig_bytes, 64).ok_or(SignatureError::Malformed {
        len: sig_bytes.len(),
    })?;
    let sig = Signature::from_slice(&raw).map_err(SignatureError::Invalid)?;
    let manifest_path = dir.join("manifest.toml");
    let manifest = std::fs::read(&manifest_path).map_err(|source| SignatureError::Io {
        path: manifest_path,
        source,
    })?;
    for (i, k) in trusted.iter().enumerate() {
        let key_bytes: Option<[u8; 32]> = hex::decode(k).ok().and_then(|v| v.try_into().ok());
        let Some(key) = key_bytes.and_then(|b| VerifyingKey::from_bytes(&b).ok()) else {
            log::warn!("store.trusted_keys[{i}] is not a valid ed25519 public key; skipped");
            continue;
        };
        if key.verify_strict(&manifest, &sig).is_ok() {
            return Ok(Some(k.to_ascii_lowercase()));
        }
    }
    Err(SignatureError::Untrusted {
        keys: trusted.len(),
    })
}
