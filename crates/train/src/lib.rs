//! FusionDepth stage-1 self-supervised training: data pipeline, view synthesis, losses, trainer.
#![warn(missing_docs)]

pub mod adam;
pub mod batch;
pub mod data;
mod error;
pub mod eval;
pub mod losses;
pub mod stage1;
pub mod trainer;
pub mod warp;

pub use batch::{PerFrame, TrainBatch};
pub use error::TrainError;
pub use losses::{LidarLoss, LossConfig, LossTerms};
pub use stage1::{stage1_forward, Stage1Output};
pub use trainer::{train, RunConfig, StepReport, TrainSummary};
pub use warp::GridConvention;
