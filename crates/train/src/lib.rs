//! FusionDepth training: stage 1 (self-supervised depth + pose with LiDAR fusion: data pipeline,
//! view synthesis, losses, trainer), the GDC teacher and stage 2 (RefineNet distillation).
//!
//! The modules depend one way: [`data`], [`eval`] and [`adam`] at the bottom, then the run
//! machinery both stages share ([`run`]: step loop, resume state, checkpoints, loss log and
//! plot), then [`stage1`], then [`stage2`] (which builds on stage 1).
#![warn(missing_docs)]

pub mod adam;
pub mod data;
mod error;
pub mod eval;
pub mod model_eval;
pub mod run;
mod settings;
pub mod stage1;
pub mod stage2;

pub use data::{PerFrame, TrainBatch};
pub use error::TrainError;
pub use fd_dist::WorldEnv;
pub use run::{RunCommon, StepReport, StepTiming, TrainSummary, RUN_CONFIG_FILE};
pub use stage1::{
    stage1_forward, train, GridConvention, LidarLoss, LossConfig, LossTerms, RunConfig,
    Stage1Output,
};
pub use stage2::{
    generate_teacher, train_refine, RefineLossConfig, RefineRunConfig, Stage1Model, TeacherConfig,
    TeacherSummary,
};
