//! The run machinery both stages use: the shared part of a run configuration and the optimiser
//! schedule ([`common`]), the step loop ([`steps`]), the resume state ([`state`]), checkpoint
//! folders ([`checkpoint`]), the CSV loss log (`log`) and the loss plot ([`plot`]).
//!
//! Nothing here knows a stage: what the loop needs of one (loader, losses, validation,
//! checkpoint writer) comes through `steps::StepStage`, so stage modules import `run` and
//! never the reverse.

pub mod checkpoint;
pub mod common;
pub(crate) mod log;
pub mod plot;
pub(crate) mod replicas;
pub mod state;
pub mod steps;

pub use checkpoint::{checkpoints_dir, latest_checkpoint};
pub use common::{OptimConfig, RunCommon, Schedule};
pub use plot::plot_loss_curve;
pub use state::RunState;
pub use steps::{
    StepReport, StepTiming, TrainSummary, DATA_BOUND_SHARE, RUN_CONFIG_FILE, TIMING_WINDOW,
};
