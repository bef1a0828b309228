//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong while loading data, training or evaluating.
// A cause that the message prints is a plain field, not a `#[source]`: an error-chain printer
// (`{:#}`) would otherwise say it twice.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    /// Network construction, forward or checkpoint I/O.
    #[error(transparent)]
    Nn(#[from] fd_nn::NnError),
    /// libtorch.
    #[error(transparent)]
    Tch(#[from] tch::TchError),
    /// KITTI data.
    #[error(transparent)]
    Kitti(#[from] fd_kitti::KittiError),
    /// LiDAR preprocessing.
    #[error(transparent)]
    Geom(#[from] fd_geom::GeomError),
    /// A training sample (its files, its settings or its buffers).
    #[error(transparent)]
    Data(#[from] fd_data::DataError),
    /// The ranks of a data-parallel run (their rendezvous, a collective, a divergence).
    #[error(transparent)]
    Dist(#[from] fd_dist::DistError),
    /// A file could not be read or written.
    #[error("{}: {cause}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        cause: std::io::Error,
    },
    /// A config file or value is invalid.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// A JSON file or document (a config, a run state, the teacher cache's info) could not be
    /// read or written.
    #[error("{what}: {cause}")]
    Json {
        /// The file, or the document's name.
        what: String,
        /// The parser's or writer's error (printed in the message, so not a `#[source]`).
        cause: serde_json::Error,
    },
    /// An image could not be encoded.
    #[error("{}: {cause}", .path.display())]
    ImageEncode {
        /// The file it was for.
        path: PathBuf,
        /// The encoder's error.
        cause: image::ImageError,
    },
    /// A metric could not be computed on a frame.
    #[error("{frame}: {cause}")]
    Metrics {
        /// The frame.
        frame: String,
        /// The cause.
        cause: fd_metrics::MetricsError,
    },
    /// GDC failed on a frame.
    #[error("{frame}: GDC: {cause}")]
    Gdc {
        /// The frame.
        frame: String,
        /// The cause.
        cause: fd_gdc::GdcError,
    },
    /// GDC on libtorch tensors failed on a frame.
    #[error("{frame}: GDC: {cause}")]
    DeviceGdc {
        /// The frame.
        frame: String,
        /// The cause.
        cause: fd_gdc_torch::DeviceGdcError,
    },
    /// Evaluating a model on a frame failed.
    #[error("evaluating frame {frame}: {cause}")]
    Evaluate {
        /// The frame.
        frame: String,
        /// The cause.
        cause: Box<TrainError>,
    },
    /// The networks lack a part this step needs (a PoseNet, a RefineNet, PDR features).
    #[error("{0}")]
    MissingNetwork(String),
    /// A checkpoint lacks a weight the model needs.
    #[error("{}: checkpoint lacks {key}", .dir.display())]
    MissingCheckpointKey {
        /// The checkpoint folder.
        dir: PathBuf,
        /// The variable name.
        key: String,
    },
    /// A frame has no ground truth where it is needed.
    #[error("{frame} has no ground truth to validate against")]
    NoGroundTruth {
        /// The frame.
        frame: String,
    },
    /// A number of a run configuration is not finite or out of its range.
    #[error("invalid setting `{key}` = {value}: {rule}")]
    InvalidSetting {
        /// The config key, e.g. `optim.lr`.
        key: String,
        /// The value given.
        value: String,
        /// What it must be.
        rule: String,
    },
    /// A data sample could not be built.
    #[error("sample {index} ({frame}): {reason}")]
    Sample {
        /// Index in the split.
        index: usize,
        /// The frame, as text.
        frame: String,
        /// What went wrong.
        reason: String,
    },
    /// The loss became NaN or infinite.
    #[error("loss is {value} at step {step}; stopped, the last good checkpoint is {}", .last_checkpoint.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "none".into()))]
    NonFiniteLoss {
        /// The optimiser step that produced it.
        step: u64,
        /// The value.
        value: f64,
        /// The newest checkpoint written before it.
        last_checkpoint: Option<PathBuf>,
    },
    /// An optimiser step left non-finite weights; no checkpoint was written from them.
    #[error("weights are not finite after step {step} (first: `{parameter}`); stopped without writing a checkpoint, the last good checkpoint is {}", .last_checkpoint.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "none".into()))]
    NonFiniteWeights {
        /// The optimiser step that produced them.
        step: u64,
        /// The first parameter (by name) with a NaN or infinite value.
        parameter: String,
        /// The newest checkpoint written before it.
        last_checkpoint: Option<PathBuf>,
    },
    /// The data loader thread stopped.
    #[error("the data loader stopped: {0}")]
    Loader(String),
}

impl TrainError {
    /// A JSON error about `what` (a path or a document's name).
    pub(crate) fn json(what: impl std::fmt::Display, cause: serde_json::Error) -> Self {
        TrainError::Json {
            what: what.to_string(),
            cause,
        }
    }

    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        TrainError::Io {
            path: path.into(),
            cause: source,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_io_cause_is_said_once() {
        let e = TrainError::io(
            "log.csv",
            std::io::Error::other("File exists (os error 17)"),
        );
        assert_eq!(e.to_string(), "log.csv: File exists (os error 17)");
        assert!(std::error::Error::source(&e).is_none());
    }

    #[test]
    fn a_json_error_names_its_file_and_is_not_a_configuration_error() {
        let cause = serde_json::from_str::<u32>("{").unwrap_err();
        let text = cause.to_string();
        let e = TrainError::json("run/state.json", cause);
        assert!(matches!(e, TrainError::Json { .. }));
        assert_eq!(e.to_string(), format!("run/state.json: {text}"));
        assert!(std::error::Error::source(&e).is_none());
    }
}
