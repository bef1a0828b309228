//! The error type of the geometry crate.

/// What can go wrong in geometric processing of user data.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GeomError {
    /// Two maps or a map and a calibration disagree in size.
    #[error("size mismatch: {what}: expected {expected}, found {found}")]
    SizeMismatch {
        /// Which quantity is mismatched.
        what: String,
        /// The expected size.
        expected: String,
        /// The size that was given.
        found: String,
    },
    /// A parameter is outside its valid range.
    #[error("invalid parameter: {0}")]
    InvalidParameter(String),
}
