//! A field of a config file or manifest that does not hold what it must.
//!
//! Every `validate()` in the crate returns this: the dotted TOML path of the field and
//! what it should be. The caller adds the file (`BoardConfig::load`, `read_manifest`).

use thiserror::Error;

/// `field` is the dotted TOML path (`arm.joints[2].min_us`); `expected` says what it must be.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("field {field}: expected {expected}")]
pub struct FieldError {
    /// Dotted TOML path of the field.
    pub field: String,
    /// What the field must hold.
    pub expected: String,
}

impl FieldError {
    /// A field error for `field`.
    pub fn new(field: impl Into<String>, expected: impl Into<String>) -> FieldError {
        FieldError {
            field: field.into(),
            expected: expected.into(),
        }
    }
}

/// `Ok` when `ok`, else a [`FieldError`] for `field`.
pub(crate) fn check(ok: bool, field: &str, expected: impl Into<String>) -> Result<(), FieldError> {
    if ok {
        Ok(())
    } else {
        Err(FieldError::new(field, expected))
    }
}
