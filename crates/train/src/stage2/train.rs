//! The stage-2 trainer: the RefineNet trained by the shared step loop
//! ([`crate::run::steps`]) on batches that carry each sample's cached GDC teacher, with the
//! other networks frozen; checkpoints hold every network, so one folder is a usable model.

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use tch::{Device, Tensor};

use fd_geom::ImageSize;
use fd_kitti::split::read_split;
use fd_kitti::{FrameRef, KittiRaw};
use fd_metrics::resize_bilinear_cv2;
use fd_nn::checkpoint::{Provenance, Stage};
use fd_nn::{CheckpointMeta, FusionModel};

use crate::adam::Adam;
use crate::data::{build_batch, DataConfig, Loader, TrainBatch, TrainDataset};
use crate::eval::EvalSummary;
use crate::run::checkpoint::{write_checkpoint, OPTIMIZER_FILE};
use crate::run::steps::{run_step_loop, LoopSettings, StepLosses, StepStage};
use crate::run::{latest_checkpoint, RunState, StepReport, TrainSummary};
use crate::stage2::config::RefineRunConfig;
use crate::stage2::refine::{
    check_refinable, copy_vars, evaluate_refined, initial_refine_model, is_refine_var,
    stage2_forward, RefineLossTerms,
};
use crate::stage2::teacher::{data_config_for, teacher_path, Stage1Model};
use crate::TrainError;

/// Stage-2 resume state stored next to each checkpoint.
pub type RefineState = RunState<RefineRunConfig>;

impl StepLosses for RefineLossTerms {
    fn total(&self) -> &Tensor {
        &self.total
    }

    fn named(&self) -> Vec<(String, f64)> {
        RefineLossTerms::named(self)
    }
}

fn teacher_plane(
    dataset: &TrainDataset,
    teacher_dir: &Path,
    index: usize,
    flipped: bool,
) -> Result<Vec<f32>, TrainError> {
    let frame = &dataset.frames()[index];
    let path = teacher_path(teacher_dir, frame);
    let native = fd_kitti::depth_io::read_depth_npy(&path)?;
    let [h, w] = dataset.config().input_hw;
    let small =
        resize_bilinear_cv2(&native, ImageSize::new(w, h)).map_err(|e| TrainError::Sample {
            index,
            frame: path.display().to_string(),
            reason: e.to_string(),
        })?;
    Ok(if flipped {
        small.flipped_lr().into_vec()
    } else {
        small.into_vec()
    })
}

/// The stage-1 loader with each sample's teacher added (native `.npy` → cv2 bilinear to the
/// input size → flipped with the sample), stacked to `[B,1,H,W]`.
fn stage2_loader(
    dataset: Arc<TrainDataset>,
    teacher_dir: PathBuf,
    batches: Vec<Vec<usize>>,
    seed: u64,
    epoch: u64,
) -> Result<Loader<(TrainBatch, Tensor)>, TrainError> {
    Loader::start_with(dataset, batches, "fd-refine", move |ds, scratch, idx| {
        let (batch, infos) = build_batch(ds, scratch, idx, seed, epoch)?;
        let [h, w] = ds.config().input_hw.map(|d| d as i64);
        let mut planes = Vec::with_capacity(idx.len() * (h * w) as usize);
        for (&i, info) in idx.iter().zip(&infos) {
            planes.extend(teacher_plane(ds, &teacher_dir, i, info.flipped)?);
        }
        let teacher = Tensor::from_slice(&planes).view([idx.len() as i64, 1, h, w]);
        Ok((batch, teacher))
    })
}

/// The training frames that have a teacher; missing ones are an error under
/// `require_all_teachers`, else left out with a warning.
fn frames_with_teachers(cfg: &RefineRunConfig) -> Result<Vec<FrameRef>, TrainError> {
    let all: Vec<FrameRef> = read_split(&cfg.common.train_split)?
        .frames()
        .cloned()
        .collect();
    let (have, missing): (Vec<_>, Vec<_>) = all
        .into_iter()
        .partition(|f| teacher_path(&cfg.teacher_dir, f).is_file());
    if !missing.is_empty() {
        let names: Vec<String> = missing
            .iter()
            .take(5)
            .map(|f| format!("{} {} {:?}", f.drive.folder(), f.frame, f.camera))
            .collect();
        let msg = format!(
            "{} of {} training frames have no teacher in {} (e.g. {}); run the GDC step first",
            missing.len(),
            missing.len() + have.len(),
            cfg.teacher_dir.display(),
            names.join(", ")
        );
        if cfg.require_all_teachers {
            return Err(TrainError::Config(msg));
        }
        tracing::warn!("{msg}; training without them");
    }
    Ok(have)
}

/// Runs (or resumes) stage-2 training. `progress` is called after every step and may stop the
/// run with `ControlFlow::Break` (nothing more is written then, as after a crash).
pub fn train_refine(
    cfg: &RefineRunConfig,
    progress: &mut dyn FnMut(&StepReport) -> ControlFlow<()>,
) -> Result<TrainSummary, TrainError> {
    cfg.validate()?;
    let world = fd_dist::WorldEnv::from_env()?;
    let device = cfg.common.start_device(&world)?;
    // Held to the end of the run: a second run into the same folder is refused.
    let _lock = cfg.common.lock_out_dir(&world, &cfg.out_dir)?;
    let stage1 = Stage1Model::load(&cfg.stage1_checkpoint, device)?;
    let s1_arch = stage1.model.nets.arch;
    check_refinable(&s1_arch)?;
    if !s1_arch.pose {
        return Err(TrainError::MissingNetwork(format!(
            "{}: stage-2 training needs the stage-1 PoseNet, which this checkpoint lacks",
            cfg.stage1_checkpoint.display()
        )));
    }
    let mpu = stage1.meta.preprocessing.metres_per_unit;
    let data = data_config_for(&stage1.meta, &cfg.common.data);
    let raw = KittiRaw::new(&cfg.common.data_dir);
    let frames = frames_with_teachers(cfg)?;
    let dataset = Arc::new(TrainDataset::new(raw.clone(), frames, data.clone())?);
    let val = cfg.common.val_frames()?;
    let settings = LoopSettings::new(
        &cfg.out_dir,
        cfg.common.seed,
        &cfg.common.optim,
        dataset.len(),
        "samples with a teacher",
        cfg.common.val_every,
        cfg.common.checkpoint_every,
        &world,
    )?;

    let model = initial_refine_model(&stage1, &cfg.loss, cfg.common.seed)?;
    let arch = model.nets.arch;
    drop(stage1.model);
    let mut params = BTreeMap::new();
    // The RefineNet's variables, buffers included: the frozen stage-1 networks are the same
    // checkpoint on every rank and never change.
    let mut refine_vars = BTreeMap::new();
    for (k, v) in model.vs.variables() {
        if is_refine_var(&k) {
            refine_vars.insert(k.clone(), v.shallow_clone());
            params.insert(k, v);
        } else {
            let _ = v.set_requires_grad(false);
        }
    }
    let mut opt = Adam::new(params, settings.schedule.lr);
    let mut state = RefineState::new(cfg);
    let replicas = cfg.common.join_replicas(&world, &refine_vars)?;
    let mut last_checkpoint = None;
    // Other ranks take rank 0's weights, moments and counters when the loop starts.
    if cfg.common.resume && world.is_primary() {
        if let Some(dir) = latest_checkpoint(&cfg.out_dir) {
            let (loaded, _) = FusionModel::from_checkpoint(&dir, device)?;
            copy_vars(&model, &loaded, &dir, true)?;
            opt.load(&dir.join(OPTIMIZER_FILE))?;
            state.resume_from(&dir)?;
            opt.steps = state.adam_steps;
            tracing::info!(step = state.step, dir = %dir.display(), "resumed stage 2");
            last_checkpoint = Some(dir);
        }
    }
    let mut meta = CheckpointMeta::new(arch, data.input_hw, Stage::Stage2);
    meta.preprocessing = stage1.meta.preprocessing.clone();
    meta.provenance = Some(Provenance {
        kind: "trained".into(),
        sources: vec![
            cfg.stage1_checkpoint.display().to_string(),
            cfg.common.train_split.display().to_string(),
        ],
        note: Some(format!(
            "fd-train stage 2 (RefineNet distilled from GDC in {}); RefineNet depth is metres, \
             the stage-1 decoder's unit is {mpu} m",
            cfg.teacher_dir.display()
        )),
    });

    let mut stage = Stage2Steps {
        model: &model,
        meta,
        dataset,
        cfg,
        data: &data,
        device,
        mpu,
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

/// Stage 2's part of the step loop.
struct Stage2Steps<'a> {
    model: &'a FusionModel,
    meta: CheckpointMeta,
    dataset: Arc<TrainDataset>,
    cfg: &'a RefineRunConfig,
    data: &'a DataConfig,
    device: Device,
    mpu: f64,
    raw: &'a KittiRaw,
    val: &'a [FrameRef],
}

impl StepStage<RefineRunConfig> for Stage2Steps<'_> {
    type Batch = (TrainBatch, Tensor);
    type Losses = RefineLossTerms;

    fn device(&self) -> tch::Device {
        self.device
    }

    fn loader(
        &self,
        batches: Vec<Vec<usize>>,
        epoch: u64,
    ) -> Result<Loader<(TrainBatch, Tensor)>, TrainError> {
        stage2_loader(
            self.dataset.clone(),
            self.cfg.teacher_dir.clone(),
            batches,
            self.cfg.common.seed,
            epoch,
        )
    }

    fn losses(
        &mut self,
        (batch, teacher): (TrainBatch, Tensor),
        state: &RefineState,
    ) -> Result<RefineLossTerms, TrainError> {
        let batch = batch.to_device(self.device);
        let teacher = teacher.to_device(self.device);
        let gated = state.step >= self.cfg.loss.distill_gate_warmup_steps;
        let out = stage2_forward(
            &self.model.nets,
            &batch,
            &teacher,
            &self.cfg.loss,
            self.cfg.grid,
            self.mpu,
            gated,
        )?;
        Ok(out.terms)
    }

    fn validate(&mut self) -> Result<Option<EvalSummary>, TrainError> {
        if self.val.is_empty() {
            return Ok(None);
        }
        let nets = &self.model.nets;
        evaluate_refined(
            nets,
            self.raw,
            self.val,
            self.data,
            self.cfg.common.val_gt,
            self.device,
        )
        .map(Some)
    }

    fn checkpoint(&mut self, opt: &Adam, state: &RefineState) -> Result<PathBuf, TrainError> {
        self.meta.step = state.step;
        self.meta.epoch = state.epoch;
        let json =
            serde_json::to_vec_pretty(state).map_err(|e| TrainError::json("stage-2 state", e))?;
        write_checkpoint(
            &self.cfg.out_dir,
            state.step,
            self.model,
            &self.meta,
            opt,
            &json,
            self.cfg.common.keep_checkpoints,
        )
    }
}
