//! The error type of the metrics crate.

use fd_geom::ImageSize;

/// What can go wrong while evaluating a prediction.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MetricsError {
    /// No pixel passed the validity mask, so every metric would be NaN.
    #[error("no valid pixels: {what}")]
    EmptyMask {
        /// Which mask was empty (GT, LiDAR, ...).
        what: String,
    },
    /// Two maps that must be the same size are not.
    #[error("size mismatch: {what}: expected {expected}, found {found}")]
    SizeMismatch {
        /// Which pair of maps disagrees.
        what: String,
        /// The reference size (usually the ground truth's).
        expected: ImageSize,
        /// The size that was given.
        found: ImageSize,
    },
    /// `Scaling::MedianLidar` was requested but no LiDAR map was given.
    #[error("median-LiDAR scaling needs a sparse LiDAR map, but none was given")]
    MissingLidar,
    /// A parameter is outside its valid range.
    #[error("invalid parameter: {0}")]
    InvalidParameter(String),
    /// A prediction value used by the metrics is NaN.
    #[error("prediction is NaN at {count} evaluated pixel(s) (first at row {row}, col {col})")]
    NanPrediction {
        /// Number of NaN values among the evaluated pixels.
        count: usize,
        /// Row of the first one.
        row: usize,
        /// Column of the first one.
        col: usize,
    },
    /// The scale ratio is zero, negative or not finite (e.g. a zero median prediction).
    #[error("unusable scale ratio {ratio} (median of the prediction zero or negative?)")]
    BadScaleRatio {
        /// The ratio that was computed or given.
        ratio: f32,
    },
    /// A map could not be built (an internal size inconsistency).
    #[error(transparent)]
    Geom(#[from] fd_geom::GeomError),
    /// JSON serialisation failed.
    #[error("JSON serialisation failed: {0}")]
    Json(#[from] serde_json::Error),
}
