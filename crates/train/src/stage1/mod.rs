//! Stage 1: self-supervised depth + pose with LiDAR fusion. The forward pass with view
//! synthesis ([`forward`], [`warp`]), the losses ([`losses`]; stage 2 reuses the photometric and
//! scale-invariant terms), the run configuration ([`config`]) and the trainer ([`trainer`]).

pub mod config;
pub mod forward;
pub mod losses;
pub mod trainer;
pub mod warp;

pub use config::{CompletionTraining, ModelConfig, RunConfig};
pub use forward::{stage1_forward, Stage1Output};
pub use losses::{LidarLoss, LossConfig, LossTerms};
pub use trainer::{train, TrainState};
pub use warp::GridConvention;
