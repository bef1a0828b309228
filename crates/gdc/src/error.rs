//! The error type of the GDC crate.

use fd_geom::ImageSize;

/// What can go wrong when correcting a depth map.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GdcError {
    /// An input map's size differs from the prediction's.
    #[error("{what} is {found}, but the predicted depth map is {expected}")]
    SizeMismatch {
        /// Which input is mismatched.
        what: &'static str,
        /// The prediction's size.
        expected: ImageSize,
        /// The size that was given.
        found: ImageSize,
    },
    /// The subsample mask does not have one entry per pixel.
    #[error("subsample mask has {found} entries, expected {expected} (one per pixel of {size})")]
    SubsampleMaskSize {
        /// The prediction's size.
        size: ImageSize,
        /// `width * height`.
        expected: usize,
        /// The mask's length.
        found: usize,
    },
    /// The parameters ask for voxel subsampling but no mask was given, or the reverse.
    #[error("{0}")]
    SubsampleMismatch(&'static str),
    /// An input holds NaN or ±∞.
    #[error("{what} holds a non-finite value ({value}) at row {row}, column {col}")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// Pixel row.
        row: usize,
        /// Pixel column.
        col: usize,
        /// The offending value.
        value: f32,
    },
    /// A calibration value is unusable (zero focal length, NaN, …).
    #[error("invalid GDC calibration: {0}")]
    InvalidCalibration(String),
    /// A parameter is outside its valid range.
    #[error("invalid GDC parameter: {0}")]
    InvalidParameter(String),
    /// All neighbour depths of a point are equal, so the reconstruction weights are undefined;
    /// returned only under [`crate::DegeneratePolicy::Fail`] (the reference's behaviour: its
    /// batched solve raises and the whole frame is given up).
    #[error(
        "the {k} neighbour depths of the point at row {row}, column {col} are all equal, so its \
         reconstruction weights are undefined"
    )]
    DegenerateNeighbourhood {
        /// Pixel row of the point.
        row: usize,
        /// Pixel column of the point.
        col: usize,
        /// Number of neighbours.
        k: usize,
    },
}
