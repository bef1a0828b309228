//! FusionDepth training: stage 1 (self-supervised depth + pose with LiDAR fusion: data pipeline,
//! view synthesis, losses, trainer), the GDC teacher and stage 2 (RefineNet distillation).
#![warn(missing_docs)]

pub mod adam;
pub mod batch;
pub mod data;
mod error;
pub mod eval;
pub mod losses;
pub mod model_eval;
pub mod refine;
mod settings;
pub mod stage1;
mod steps;
pub mod teacher;
pub mod trainer;
pub mod warp;

pub use batch::{PerFrame, TrainBatch};
pub use error::TrainError;
pub use losses::{LidarLoss, LossConfig, LossTerms};
pub use refine::{train_refine, RefineLossConfig, RefineRunConfig};
pub use stage1::{stage1_forward, Stage1Output};
pub use steps::RUN_CONFIG_FILE;
pub use teacher::{generate_teacher, Stage1Model, TeacherConfig, TeacherSummary};
pub use trainer::{train, RunConfig, StepReport, TrainSummary};
pub use warp::GridConvention;
