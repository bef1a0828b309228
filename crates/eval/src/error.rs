//! The crate's error type: every variant names the file or frame and the problem.

use std::path::PathBuf;

use fd_geom::ImageSize;

/// What can go wrong while evaluating predictions.
// A cause that the message prints is a plain field, not a `#[source]`: an error-chain printer
// (`{:#}`) would otherwise say it twice.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// A depth, GT or dataset file could not be read or written (the error names the file).
    #[error(transparent)]
    Kitti(#[from] fd_kitti::KittiError),
    /// A folder could not be listed or created.
    #[error("{}: {cause}", .path.display())]
    Io {
        /// The folder.
        path: PathBuf,
        /// The cause.
        cause: std::io::Error,
    },
    /// A folder that should hold depth files holds none.
    #[error("{}: no {what} files (`<index>.npy|png`)", .dir.display())]
    NoFiles {
        /// The folder.
        dir: PathBuf,
        /// "GT", "prediction", …
        what: &'static str,
    },
    /// No prediction file for a GT file.
    #[error("{}: no prediction `{stem}.npy` or `{stem}.png` for GT `{stem}`", .dir.display())]
    MissingPrediction {
        /// The prediction folder.
        dir: PathBuf,
        /// The GT file's stem.
        stem: String,
    },
    /// A prediction holding NaN or infinite values.
    #[error("{}: {count} of {total} prediction values are NaN or infinite", .path.display())]
    NonFinite {
        /// The prediction.
        path: PathBuf,
        /// Non-finite values.
        count: usize,
        /// All values.
        total: usize,
    },
    /// A prediction whose size differs from its GT's where no resizing is done.
    #[error("{source_name}: prediction is {pred}, the GT of {frame} is {gt}")]
    SizeMismatch {
        /// The prediction (file or frame).
        source_name: String,
        /// Its size.
        pred: ImageSize,
        /// The frame.
        frame: String,
        /// The GT's size.
        gt: ImageSize,
    },
    /// A metric computation failed on one image (empty mask, bad sizes, …).
    #[error("evaluating {what}: {cause}")]
    Metrics {
        /// The prediction (file or frame) and its GT.
        what: String,
        /// The cause.
        cause: fd_metrics::MetricsError,
    },
    /// An image could not be built (sizes differ, …).
    #[error("{what}: {cause}")]
    Image {
        /// The image.
        what: String,
        /// The cause.
        cause: fd_geom::GeomError,
    },
    /// A completion root whose val selection has no frames.
    #[error("{}: the val selection has no frames", .root.display())]
    EmptySelection {
        /// The completion root.
        root: PathBuf,
    },
    /// Options that do not go together.
    #[error("{0}")]
    Options(String),
    /// Every image failed or none was given: there is nothing to report.
    #[error("no image could be evaluated")]
    NothingEvaluated,
    /// The JSON report could not be serialised.
    #[error("JSON report: {cause}")]
    Report {
        /// The cause.
        cause: fd_metrics::MetricsError,
    },
}

impl EvalError {
    pub(crate) fn io(path: &std::path::Path, cause: std::io::Error) -> Self {
        Self::Io {
            path: path.to_owned(),
            cause,
        }
    }
}
