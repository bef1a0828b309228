//! The stage-1 trainer: Adam with the official schedule derived from the batch size, seeded
//! runs, the shared step loop ([`crate::run::steps`]) with a progress callback, validation on a
//! held-out split (or a completion layout's val selection), atomic checkpoints every N steps and
//! every epoch, exact resume (weights, Adam moments, step), a NaN stop, a CSV loss log, a JSONL
//! validation log and a loss-curve PNG.

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::Arc;

use tch::Tensor;

use fd_geom::{ImageSize, PdrWindow};
use fd_kitti::completion::{CompletionDataset, CompletionFrame, CompletionSet};
use fd_kitti::split::read_split;
use fd_kitti::{FrameRef, KittiRaw};
use fd_nn::checkpoint::{Provenance, Stage};
use fd_nn::{CheckpointMeta, FusionModel, LidarInput};

use crate::adam::{trainable, Adam};
use crate::data::{Loader, TrainBatch, TrainDataset};
use crate::eval::{evaluate, evaluate_completion_with, predict_disparity, EvalSummary};
use crate::run::checkpoint::{write_checkpoint, OPTIMIZER_FILE};
use crate::run::steps::{run_step_loop, LoopSettings, StepLosses, StepStage};
use crate::run::{latest_checkpoint, RunState, StepReport, TrainSummary};
use crate::stage1::config::RunConfig;
use crate::stage1::forward::stage1_forward;
use crate::stage1::losses::LossTerms;
use crate::TrainError;

/// Stage-1 resume state stored next to each checkpoint.
pub type TrainState = RunState<RunConfig>;

impl StepLosses for LossTerms {
    fn total(&self) -> &Tensor {
        &self.total
    }

    fn named(&self) -> Vec<(String, f64)> {
        LossTerms::named(self)
    }
}

/// The stage-1 checkpoint of `state` (metadata from its run config).
fn save_checkpoint(
    model: &FusionModel,
    opt: &Adam,
    state: &TrainState,
    input_hw: [usize; 2],
) -> Result<PathBuf, TrainError> {
    let mut meta = CheckpointMeta::new(model.nets.arch, input_hw, Stage::Stage1);
    meta.step = state.step;
    meta.epoch = state.epoch;
    meta.preprocessing.pdr_mode = state.config.common.data.pdr_mode;
    meta.preprocessing.beams = state.config.common.data.beams.clone();
    meta.preprocessing.lidar_alignment = state.config.common.data.lidar_alignment;
    meta.preprocessing.metres_per_unit = state.config.loss.lidar.metres_per_unit();
    meta.preprocessing.resize = state.config.common.data.resize;
    meta.preprocessing.lidar_input = if state.config.completion.is_some() {
        LidarInput::FullScan
    } else {
        state.config.common.data.lidar_input
    };
    // The window the data pipeline used: without an explicit one, the official window scaled
    // to the input size (not the 192×640 default of the metadata type).
    meta.preprocessing.pdr_window = state
        .config
        .common
        .data
        .pdr_window
        .unwrap_or_else(|| PdrWindow::official_for(ImageSize::new(input_hw[1], input_hw[0])));
    meta.provenance = Some(Provenance {
        kind: "trained".into(),
        sources: vec![match &state.config.completion {
            Some(c) => format!("KITTI depth completion {} (train)", c.root.display()),
            None => state.config.common.train_split.display().to_string(),
        }],
        note: Some(format!(
            "fd-train stage 1, metres per depth unit {}",
            state.config.loss.lidar.metres_per_unit()
        )),
    });
    let json = serde_json::to_vec_pretty(state).map_err(|e| TrainError::json("train state", e))?;
    write_checkpoint(
        &state.config.out_dir,
        state.step,
        model,
        &meta,
        opt,
        &json,
        state.config.common.keep_checkpoints,
    )
}

/// The validation set of a run.
enum ValSet {
    /// Frames of the validation split (KITTI raw).
    Raw(Vec<FrameRef>),
    /// Frames of a completion layout's val selection.
    Completion {
        ds: CompletionDataset,
        frames: Vec<CompletionFrame>,
        crop: ImageSize,
    },
}

impl ValSet {
    fn is_empty(&self) -> bool {
        match self {
            ValSet::Raw(f) => f.is_empty(),
            ValSet::Completion { frames, .. } => frames.is_empty(),
        }
    }
}

fn val_set(cfg: &RunConfig) -> Result<ValSet, TrainError> {
    let Some(c) = &cfg.completion else {
        return Ok(ValSet::Raw(cfg.common.val_frames()?));
    };
    let ds = CompletionDataset::new(&c.root, &cfg.common.data_dir);
    let all = match ds.frames(CompletionSet::ValSelection) {
        Ok(f) => f,
        Err(fd_kitti::KittiError::Missing { path, .. }) => {
            tracing::warn!(
                "{}: no val selection, training without validation",
                path.display()
            );
            Vec::new()
        }
        Err(e) => return Err(e.into()),
    };
    let n = cfg.common.val_max_frames;
    let frames = if n == 0 || all.len() <= n {
        all
    } else {
        (0..n).map(|i| all[i * all.len() / n].clone()).collect()
    };
    Ok(ValSet::Completion {
        ds,
        frames,
        crop: c.crop(),
    })
}

/// Runs (or resumes) stage-1 training. `progress` is called after every step and may stop the
/// run with `ControlFlow::Break` (nothing more is written then, as after a crash).
///
/// Launched as one of several ranks (`WORLD_SIZE` > 1, as torchrun sets it) the run is
/// data-parallel: see [`crate::run::steps`]' loop; rank 0 alone holds the folder lock, reads a
/// checkpoint to resume from and writes.
pub fn train(
    cfg: &RunConfig,
    progress: &mut dyn FnMut(&StepReport) -> ControlFlow<()>,
) -> Result<TrainSummary, TrainError> {
    cfg.validate()?;
    let world = fd_dist::WorldEnv::from_env()?;
    let device = cfg.common.start_device(&world)?;
    // Held to the end of the run: a second run into the same folder is refused.
    let _lock = cfg.common.lock_out_dir(&world, &cfg.out_dir)?;
    let raw = KittiRaw::new(&cfg.common.data_dir);
    let dataset = Arc::new(match &cfg.completion {
        None => TrainDataset::from_split_file(
            raw.clone(),
            &cfg.common.train_split,
            cfg.common.data.clone(),
        )?,
        Some(c) => {
            let only: Option<Vec<FrameRef>> = if cfg.common.train_split.as_os_str().is_empty() {
                None
            } else {
                Some(
                    read_split(&cfg.common.train_split)?
                        .frames()
                        .cloned()
                        .collect(),
                )
            };
            TrainDataset::completion(
                CompletionDataset::new(&c.root, &cfg.common.data_dir),
                c.crop(),
                only.as_deref(),
                cfg.common.data.clone(),
            )?
        }
    });
    let val = val_set(cfg)?;
    let settings = LoopSettings::new(
        &cfg.out_dir,
        cfg.common.seed,
        &cfg.common.optim,
        dataset.len(),
        "samples",
        cfg.common.val_every,
        cfg.common.checkpoint_every,
        &world,
    )?;

    tch::manual_seed(cfg.common.seed as i64);
    let mut model = FusionModel::new(cfg.model.architecture(), device);
    if let Some(p) = &cfg.model.imagenet {
        model.load_imagenet(p)?;
    }
    let params = trainable(&model.vs);
    let mut opt = Adam::new(params, settings.schedule.lr);
    let mut state = TrainState::new(cfg);
    let replicas = cfg
        .common
        .join_replicas(&world, &model.vs.variables().into_iter().collect())?;
    let mut last_checkpoint = None;
    // Other ranks take rank 0's weights, moments and counters when the loop starts.
    if cfg.common.resume && world.is_primary() {
        if let Some(dir) = latest_checkpoint(&cfg.out_dir) {
            let (loaded, _) = FusionModel::from_checkpoint(&dir, device)?;
            let src = loaded.vs.variables();
            tch::no_grad(|| -> Result<(), TrainError> {
                for (k, mut v) in model.vs.variables() {
                    let s = src
                        .get(&k)
                        .ok_or_else(|| TrainError::MissingCheckpointKey {
                            dir: dir.to_path_buf(),
                            key: k.clone(),
                        })?;
                    v.f_copy_(s)?;
                }
                Ok(())
            })?;
            opt.load(&dir.join(OPTIMIZER_FILE))?;
            state.resume_from(&dir)?;
            opt.steps = state.adam_steps;
            tracing::info!(step = state.step, dir = %dir.display(), "resumed");
            last_checkpoint = Some(dir);
        }
    }

    let mut stage = Stage1Steps {
        model: &model,
        dataset,
        cfg,
        device,
        raw: &raw,
        val: &val,
    };
    run_step_loop(
        &settings,
        &mut stage,
        &mut opt,
        &mut state,
        last_checkpoint,
        replicas.as_ref(),
        progress,
    )
}

/// Stage 1's part of the step loop.
struct Stage1Steps<'a> {
    model: &'a FusionModel,
    dataset: Arc<TrainDataset>,
    cfg: &'a RunConfig,
    device: tch::Device,
    raw: &'a KittiRaw,
    val: &'a ValSet,
}

impl StepStage<RunConfig> for Stage1Steps<'_> {
    type Batch = TrainBatch;
    type Losses = LossTerms;

    fn device(&self) -> tch::Device {
        self.device
    }

    fn loader(
        &self,
        batches: Vec<Vec<usize>>,
        epoch: u64,
    ) -> Result<Loader<TrainBatch>, TrainError> {
        Loader::start(self.dataset.clone(), batches, self.cfg.common.seed, epoch)
    }

    fn losses(&mut self, batch: TrainBatch, _: &TrainState) -> Result<LossTerms, TrainError> {
        let batch = batch.to_device(self.device);
        let out = stage1_forward(
            &self.model.nets,
            &batch,
            &self.cfg.loss,
            self.cfg.grid,
            true,
        )?;
        Ok(out.terms)
    }

    fn validate(&mut self) -> Result<Option<EvalSummary>, TrainError> {
        let (cfg, nets, device) = (self.cfg, &self.model.nets, self.device);
        let mpu = cfg.loss.lidar.metres_per_unit();
        if self.val.is_empty() {
            return Ok(None);
        }
        Ok(Some(match self.val {
            ValSet::Raw(frames) => evaluate(
                nets,
                self.raw,
                frames,
                &cfg.common.data,
                cfg.common.val_gt,
                mpu,
                device,
            )?,
            ValSet::Completion { ds, frames, crop } => evaluate_completion_with(
                &|f| predict_disparity(nets, f, device),
                ds,
                frames,
                *crop,
                &cfg.common.data,
                mpu,
            )?,
        }))
    }

    fn checkpoint(&mut self, opt: &Adam, state: &TrainState) -> Result<PathBuf, TrainError> {
        save_checkpoint(self.model, opt, state, self.cfg.common.data.input_hw)
    }
}
