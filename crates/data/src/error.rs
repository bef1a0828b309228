//! The crate's error type.

/// Everything that can go wrong while building training samples.
// A cause that the message prints is a plain field, not a `#[source]`: an error-chain printer
// (`{:#}`) would otherwise say it twice.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DataError {
    /// KITTI data (a missing or malformed image, scan, calibration or split file).
    #[error(transparent)]
    Kitti(#[from] fd_kitti::KittiError),
    /// LiDAR preprocessing.
    #[error(transparent)]
    Geom(#[from] fd_geom::GeomError),
    /// A data setting is out of its range.
    #[error("invalid data setting `{key}` = {value}: {rule}")]
    InvalidSetting {
        /// The config key, e.g. `data.flip_prob`.
        key: &'static str,
        /// The value given.
        value: String,
        /// What it must be.
        rule: &'static str,
    },
    /// The training set has no sample.
    #[error("the training set has no frames: {why}")]
    NoFrames {
        /// Why (the split, or what the completion layout lacks).
        why: String,
    },
    /// A sample index past the end of the set.
    #[error("sample {index} is out of range (the set has {len})")]
    OutOfRange {
        /// The index asked for.
        index: usize,
        /// The number of samples.
        len: usize,
    },
    /// A sample could not be built from its files.
    #[error("sample {index} ({frame}): {reason}")]
    Sample {
        /// Index in the split.
        index: usize,
        /// The frame, as text.
        frame: String,
        /// What went wrong.
        reason: String,
    },
    /// Output buffers handed to [`crate::TrainDataset::sample_into`] have the wrong length.
    #[error("sample buffer `{field}` holds {got} values, the sample needs {expected}")]
    BufferSize {
        /// The field.
        field: &'static str,
        /// Its length.
        got: usize,
        /// The length the sample needs.
        expected: usize,
    },
}
