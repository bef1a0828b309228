//! Stage 2: the GDC teacher generated from a frozen stage-1 model ([`teacher`]) and the
//! RefineNet distilled from it ([`refine`]: forward, losses and evaluation; [`config`]: the run
//! configuration; [`train`]: the trainer). Stage 2 builds on stage 1, never the reverse.

pub mod config;
pub mod refine;
pub mod teacher;
pub mod train;

pub use config::{PoseTranslation, RefineLossConfig, RefineRunConfig};
pub use refine::{
    evaluate_refined, initial_refine_model, predict_refined_disparity, refine_forward,
    stage2_forward, RefineLossTerms, Stage2Output,
};
pub use teacher::{generate_teacher, Stage1Model, TeacherConfig, TeacherSummary};
pub use train::{train_refine, RefineState};
