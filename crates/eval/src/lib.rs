//! Evaluation runs that need no network: prediction files against GT files (the Eigen protocol
//! or the completion metrics), the KITTI depth-completion val selection (from files, or from
//! predictions a caller makes in memory), the report (table + JSON) and the colour images of the
//! first frames. Model evaluation builds on it in `fd-infer`.
#![warn(missing_docs)]

pub mod completion;
mod error;
pub mod files;
pub mod report;

pub use completion::{evaluate_val_selection, val_selection, CompletionEval};
pub use error::EvalError;
pub use files::{
    depth_files, evaluate_folders, find, prediction_at, FileEvalOptions, PredKind, Protocol,
};
pub use report::{write_images, Report};
