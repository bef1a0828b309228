//! Stage 2 (reference §6.4, §8.2, §10.2): the RefineNet decoder trained on top of the frozen
//! stage-1 networks with the photometric + smoothness loss of stage 1 and the scale-invariant
//! distillation term against the cached GDC teacher ([`crate::teacher`]).
//!
//! Differences from the official `refiner.py`, on purpose:
//! - The frozen networks stay in eval mode: BatchNorm uses and keeps its stage-1 running
//!   statistics (the official `set_train()` lets them drift and saves the drifted values).
//! - By default the frozen poses' translations are converted to metres (× the stage-1 metres per
//!   unit) before warping with the refined depth, which the distillation makes metric; the
//!   official code warps metric depth with poses at the stage-1 scale, so its photometric and
//!   distillation terms pull towards different scales ([`PoseTranslation::AsPredicted`]).
//! - The LiDAR-ratio window of the refine maps is the reference's 192×640 Garg window scaled to
//!   the input size ([`RatioWindow::for_input`]; identical at 192×640).
//!
//! A stage-2 checkpoint holds every network (the stage-1 ones unchanged), so one folder is a
//! usable model. Its metadata keeps the stage-1 preprocessing, `metres_per_unit` included (it
//! describes the stage-1 decoder that feeds the refine maps); the RefineNet output is metres.

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use tch::{Device, Tensor};

use fd_geom::{DepthMap, ImageSize};
use fd_kitti::split::read_split;
use fd_kitti::{FrameRef, KittiRaw};
use fd_metrics::resize_bilinear_cv2;
use fd_nn::checkpoint::{Provenance, Stage};
use fd_nn::geometry::transformation_from_parameters;
use fd_nn::nets::{RefineForward, RefineInput};
use fd_nn::pose::RelPose;
use fd_nn::refine::RatioWindow;
use fd_nn::{
    Architecture, CheckpointMeta, Fusion, FusionModel, FusionNets, Intrinsics, ModelOutput,
    PerScale, SourcePoses,
};

use crate::adam::Adam;
use crate::batch::TrainBatch;
use crate::data::{collate, DataConfig, Loader, TrainDataset, TrainSample};
use crate::eval::{evaluate_with, model_disparity, EvalFrame, EvalSummary, GtSource};
use crate::losses::{lidar_si_loss, stage1_losses, LidarLoss, LossConfig, LossTerms};
use crate::stage1::{loss_inputs, synthesise_views};
use crate::steps::{run_step_loop, LoopSettings, RunState, StepStage};
use crate::teacher::{data_config_for, teacher_path, Stage1Model};
use crate::trainer::{
    latest_checkpoint, select_val_frames, write_checkpoint, OptimConfig, StepReport, TrainSummary,
    OPTIMIZER_FILE,
};
use crate::warp::GridConvention;
use crate::TrainError;

/// How the frozen stage-1 pose translations are used with the refined (metric) depth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PoseTranslation {
    /// × the stage-1 metres per unit, consistent with metric depth.
    #[default]
    #[serde(alias = "to-metres")]
    ToMetres,
    /// As predicted (stage-1 units), as the official refiner does.
    #[serde(alias = "as-predicted")]
    AsPredicted,
}

/// Stage-2 loss settings. `Default` has the official terms and weights but starts the fresh
/// RefineNet at 10 m and applies the 2 m gate only after 1000 steps: from the official start
/// (≈ 0.2 m everywhere, gate from step 0) no pixel passes the gate, so the distillation term is
/// empty (measured on a synthetic drive: 0 pixels in 40 steps, depth unchanged).
/// [`RefineLossConfig::official`] is the reference's exact setup.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineLossConfig {
    /// Photometric, auto-mask and smoothness settings (its LiDAR term is not used).
    pub photometric: LossConfig,
    /// Weight on √(mean g² − focus·mean(g)²) at scale 0: 0.008 × 10 × 4 / 4 = 0.08.
    pub distill_weight: f64,
    /// |D − G| < gate (metres, 2.0).
    pub distill_gate_m: f64,
    /// Steps before the gate applies (0 = official). The fresh RefineNet predicts ≈ 0.2 m
    /// everywhere, so under the gate the term is empty until the photometric loss has moved it.
    pub distill_gate_warmup_steps: u64,
    /// Variance focus of the log error (0.3).
    pub distill_variance_focus: f64,
    /// Depth range (metres): G > min, min < D < max (1e‑3, 80).
    pub distill_range_m: [f64; 2],
    /// Pose translation scale for the warp.
    pub pose_translation: PoseTranslation,
    /// Start a fresh RefineNet at this depth (metres) everywhere by setting its four
    /// disparity-head biases; None = PyTorch's default init (sigmoid ≈ 0.5, ≈ 0.2 m), the
    /// official one. Either way the weights are ordinary RefineNet weights.
    pub init_depth_m: Option<f64>,
}

impl Default for RefineLossConfig {
    fn default() -> Self {
        Self {
            photometric: LossConfig {
                lidar: LidarLoss::Off,
                ..LossConfig::default()
            },
            distill_weight: 0.08,
            distill_gate_m: 2.0,
            distill_gate_warmup_steps: 1000,
            distill_variance_focus: 0.3,
            distill_range_m: [1e-3, 80.0],
            pose_translation: PoseTranslation::default(),
            init_depth_m: Some(10.0),
        }
    }
}

impl RefineLossConfig {
    /// The official refiner: default init, gate from the first step, poses as predicted.
    pub fn official() -> Self {
        Self {
            distill_gate_warmup_steps: 0,
            pose_translation: PoseTranslation::AsPredicted,
            init_depth_m: None,
            ..Self::default()
        }
    }

    /// The distillation term as a [`lidar_si_loss`] configuration; `gated` selects the gate.
    fn distill_config(&self, gated: bool) -> LossConfig {
        LossConfig {
            lidar_weight: self.distill_weight,
            lidar_gate_m: if gated {
                self.distill_gate_m
            } else {
                f64::INFINITY
            },
            lidar_variance_focus: self.distill_variance_focus,
            lidar_range_m: self.distill_range_m,
            ..LossConfig::default()
        }
    }
}

/// One stage-2 run. The input size and LiDAR preprocessing come from the stage-1 checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineRunConfig {
    /// Stage-1 checkpoint (ours or an official folder); its networks are frozen.
    pub stage1_checkpoint: PathBuf,
    /// Teacher cache written by [`crate::teacher::generate_teacher`].
    pub teacher_dir: PathBuf,
    /// KITTI raw root.
    pub data_dir: PathBuf,
    /// Training split file.
    pub train_split: PathBuf,
    /// Held-out validation split; None = no validation.
    pub val_split: Option<PathBuf>,
    /// Where checkpoints and logs go.
    pub out_dir: PathBuf,
    /// Augmentation, resize filter, workers (size and LiDAR settings are the checkpoint's).
    pub data: DataConfig,
    /// Optimiser (official schedule formulas as in stage 1).
    pub optim: OptimConfig,
    /// Losses.
    pub loss: RefineLossConfig,
    /// View-synthesis sampling convention.
    pub grid: GridConvention,
    /// Seed of the RefineNet init, data order, augmentation and the tie-break noise.
    pub seed: u64,
    /// `cpu`, `cuda` or `cuda:N`.
    pub device: String,
    /// Checkpoint every this many steps (0 = only at epoch ends).
    pub checkpoint_every: u64,
    /// Validate every this many steps (0 = only at epoch ends).
    pub val_every: u64,
    /// At most this many validation frames (0 = all).
    pub val_max_frames: usize,
    /// Validation GT.
    pub val_gt: GtSource,
    /// Continue from the newest checkpoint in `out_dir` if there is one.
    pub resume: bool,
    /// libtorch intra-op threads (0 = libtorch's default).
    pub torch_threads: usize,
    /// Fail when a training frame has no cached teacher (otherwise it is left out, with a warning).
    pub require_all_teachers: bool,
    /// Keep only the newest this many checkpoints (0 = all; each holds every network).
    pub keep_checkpoints: usize,
}

impl Default for RefineRunConfig {
    fn default() -> Self {
        Self {
            stage1_checkpoint: PathBuf::new(),
            teacher_dir: PathBuf::new(),
            data_dir: PathBuf::new(),
            train_split: PathBuf::new(),
            val_split: None,
            out_dir: PathBuf::from("runs/stage2"),
            data: DataConfig::default(),
            optim: OptimConfig::default(),
            loss: RefineLossConfig::default(),
            grid: GridConvention::default(),
            seed: 0,
            device: "cpu".into(),
            checkpoint_every: 1000,
            val_every: 2000,
            val_max_frames: 200,
            val_gt: GtSource::Velodyne,
            resume: false,
            torch_threads: 0,
            require_all_teachers: true,
            keep_checkpoints: 3,
        }
    }
}

impl RefineRunConfig {
    /// Reads a JSON config (unknown keys are errors).
    pub fn from_json_file(path: &Path) -> Result<Self, TrainError> {
        let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
        serde_json::from_slice(&bytes).map_err(|e| TrainError::json(path.display(), e))
    }
}

/// The stage-2 forward ([`FusionNets::refine_t`]): the frozen stage-1 part under `no_grad` in
/// eval mode, then the RefineNet decoder (with autograd when it is enabled).
pub fn refine_forward(nets: &FusionNets, input: &RefineInput) -> Result<RefineForward, TrainError> {
    check_refinable(&nets.arch)?;
    if nets.refine.is_none() {
        return Err(TrainError::MissingNetwork(
            "these networks have no RefineNet".into(),
        ));
    }
    Ok(nets.refine_t(input)?)
}

fn check_refinable(arch: &Architecture) -> Result<(), TrainError> {
    if arch.fusion != Fusion::Feature {
        return Err(TrainError::Config(format!(
            "RefineNet needs the feature-fusion stage-1 network (image and PDR encoders), not {:?}",
            arch.fusion
        )));
    }
    Ok(())
}

/// The loss terms of one stage-2 batch.
#[derive(Debug)]
pub struct RefineLossTerms {
    /// Photometric + smoothness over 4 scales, as stage 1 (its `total` is Σ_s/4).
    pub photometric: LossTerms,
    /// Weighted distillation term (0 when no pixel passes the mask).
    pub distill: Tensor,
    /// Pixels that passed the distillation mask.
    pub distill_valid: i64,
    /// photometric.total + distill.
    pub total: Tensor,
}

impl RefineLossTerms {
    /// `(name, value)` pairs for logs: `total`, `distill`, `distill_valid`, then the stage-1
    /// photometric terms (its `lidar_*` columns are 0).
    pub fn named(&self) -> Vec<(String, f64)> {
        let mut out = vec![
            ("total".to_owned(), self.total.double_value(&[])),
            ("distill".to_owned(), self.distill.double_value(&[])),
            ("distill_valid".to_owned(), self.distill_valid as f64),
        ];
        out.extend(
            self.photometric
                .named()
                .into_iter()
                .skip(1)
                .filter(|(k, _)| !k.starts_with("lidar_")),
        );
        out
    }
}

/// What one stage-2 forward computed.
#[derive(Debug)]
pub struct Stage2Output {
    /// RefineNet output (sigmoid disparities per scale).
    pub refined: RefineForward,
    /// Refined depth in metres at scale 0 from each upsampled disparity.
    pub depth_m: PerScale<Tensor>,
    /// The losses.
    pub terms: RefineLossTerms,
}

/// Frozen stage-1 poses (eval mode, no autograd), translations scaled by `scale`.
fn frozen_poses(
    nets: &FusionNets,
    batch: &TrainBatch,
    scale: f64,
) -> Result<SourcePoses, TrainError> {
    let pose = nets.pose.as_ref().ok_or_else(|| {
        TrainError::MissingNetwork("stage-2 training needs the stage-1 PoseNet".into())
    })?;
    Ok(tch::no_grad(|| {
        let pdr = nets
            .arch
            .pose_pdr
            .then_some([&batch.pdr.prev, &batch.pdr.cur, &batch.pdr.next]);
        let p = pose.predict_t(batch.color_aug.as_array(), pdr, false);
        if scale == 1.0 {
            return p;
        }
        let rescale = |r: RelPose, invert: bool| {
            let translation = &r.translation * scale;
            RelPose {
                src_from_cur: transformation_from_parameters(
                    &r.axisangle.select(1, 0),
                    &translation.select(1, 0),
                    invert,
                ),
                axisangle: r.axisangle,
                translation,
            }
        };
        SourcePoses {
            prev: rescale(p.prev, true),
            next: rescale(p.next, false),
        }
    }))
}

/// The stage-2 forward and loss (reference `refiner.py` `process_batch` + `compute_losses`).
/// `teacher_m`: GDC target `[B,1,H,W]` (metres, flipped with the sample); `metres_per_unit`:
/// the stage-1 units of the poses; `gated`: whether the |D − G| gate applies.
pub fn stage2_forward(
    nets: &FusionNets,
    batch: &TrainBatch,
    teacher_m: &Tensor,
    loss: &RefineLossConfig,
    grid: GridConvention,
    metres_per_unit: f64,
    gated: bool,
) -> Result<Stage2Output, TrainError> {
    let [h, w] = batch.hw();
    let refined = refine_forward(
        nets,
        &RefineInput {
            color: &batch.color_aug.cur,
            pdr: &batch.pdr.cur,
            lidar_div100: &batch.lidar_div100,
            inv_k: &batch.inv_k,
            window: RatioWindow::for_input([h as usize, w as usize]),
        },
    )?;
    let scale = match loss.pose_translation {
        PoseTranslation::ToMetres => metres_per_unit,
        PoseTranslation::AsPredicted => 1.0,
    };
    let poses = frozen_poses(nets, batch, scale)?;
    let disp = &refined.out.disp;
    let (depth_m, warped) = synthesise_views(batch, disp, &poses, grid);
    let (common, scales) = loss_inputs(batch, disp, &depth_m, &warped);
    let photo_cfg = LossConfig {
        lidar: LidarLoss::Off,
        ..loss.photometric.clone()
    };
    let (photometric, _) = stage1_losses(&common, &scales, &photo_cfg);
    let (distill, distill_valid) =
        lidar_si_loss(&depth_m[0], teacher_m, &loss.distill_config(gated));
    let total = &photometric.total + &distill;
    Ok(Stage2Output {
        refined,
        depth_m,
        terms: RefineLossTerms {
            photometric,
            distill,
            distill_valid,
            total,
        },
    })
}

/// 1/(refined depth in metres) at the network resolution for one prepared frame (eval mode;
/// `data` supplies the intrinsics of the refine maps): the form [`evaluate_with`] and the
/// official scripts take (cv2 resize of the disparity to the GT size, then invert).
pub fn predict_refined_disparity(
    nets: &FusionNets,
    frame: &EvalFrame,
    data: &DataConfig,
    device: Device,
) -> Result<DepthMap, TrainError> {
    model_disparity(
        nets,
        frame,
        ModelOutput::Refined,
        Intrinsics::from_normalised(data.intrinsics),
        device,
    )
}

/// Evaluates the RefineNet output of a stage-2 model (metric protocol: metres, factor 1).
pub fn evaluate_refined(
    nets: &FusionNets,
    raw: &KittiRaw,
    frames: &[FrameRef],
    data: &DataConfig,
    gt: GtSource,
    device: Device,
) -> Result<EvalSummary, TrainError> {
    evaluate_with(
        &|f| predict_refined_disparity(nets, f, data, device),
        raw,
        frames,
        data,
        gt,
        1.0,
    )
}

/// Stage-2 resume state stored next to each checkpoint.
pub type RefineState = RunState<RefineRunConfig>;

/// Stage-1 variables the refiner keeps frozen: every variable outside the RefineNet.
fn is_refine_var(name: &str) -> bool {
    name.starts_with("refine2d_decoder.")
}

fn copy_vars(
    dst: &FusionModel,
    src: &FusionModel,
    what: &Path,
    all: bool,
) -> Result<(), TrainError> {
    let from = src.vs.variables();
    tch::no_grad(|| -> Result<(), TrainError> {
        for (k, mut v) in dst.vs.variables() {
            match from.get(&k) {
                Some(s) => {
                    v.f_copy_(s)?;
                }
                None if all || !is_refine_var(&k) => {
                    return Err(TrainError::MissingCheckpointKey {
                        dir: what.to_path_buf(),
                        key: k.clone(),
                    });
                }
                None => {}
            }
        }
        Ok(())
    })
}

/// The stage-2 networks before training: the stage-1 architecture plus a RefineNet initialised
/// from `seed` (and [`RefineLossConfig::init_depth_m`]), with every stage-1 variable copied in.
/// A stage-1 folder that already has a RefineNet initialises it too (as the reference loads an
/// existing `refine2d_decoder.pth`).
pub fn initial_refine_model(
    stage1: &Stage1Model,
    loss: &RefineLossConfig,
    seed: u64,
) -> Result<FusionModel, TrainError> {
    let s1_arch = stage1.model.nets.arch;
    check_refinable(&s1_arch)?;
    tch::manual_seed(seed as i64);
    let model = FusionModel::new(
        Architecture {
            refine: true,
            ..s1_arch
        },
        stage1.device,
    );
    if let Some(d) = loss.init_depth_m {
        init_refine_depth(&model, d)?;
    }
    copy_vars(&model, &stage1.model, &stage1.dir, false)?;
    Ok(model)
}

/// Sets the biases of the RefineNet's disparity heads so that it starts at `depth_m`:
/// sigmoid⁻¹((1/depth − 1/100)/(1/0.1 − 1/100)).
fn init_refine_depth(model: &FusionModel, depth_m: f64) -> Result<(), TrainError> {
    let (lo, hi) = (fd_nn::geometry::MIN_DEPTH, fd_nn::geometry::MAX_DEPTH);
    if !(depth_m > lo && depth_m < hi) {
        return Err(TrainError::Config(format!(
            "init_depth_m = {depth_m} must lie strictly between {lo} and {hi}"
        )));
    }
    let disp = (1.0 / depth_m - 1.0 / hi) / (1.0 / lo - 1.0 / hi);
    let logit = (disp / (1.0 - disp)).ln();
    let heads: Vec<String> = (0..4)
        .map(|s| {
            format!(
                "refine2d_decoder.decoder.{}.conv.bias",
                fd_nn::layers::dispconv_slot(s)
            )
        })
        .collect();
    let vars = model.vs.variables();
    tch::no_grad(|| -> Result<(), TrainError> {
        for h in &heads {
            let v = vars
                .get(h)
                .ok_or_else(|| TrainError::MissingNetwork(format!("the RefineNet has no {h}")))?;
            let _ = v.shallow_clone().fill_(logit);
        }
        Ok(())
    })
}

fn teacher_plane(
    dataset: &TrainDataset,
    teacher_dir: &Path,
    sample: &TrainSample,
) -> Result<Vec<f32>, TrainError> {
    let frame = &dataset.frames()[sample.index];
    let path = teacher_path(teacher_dir, frame);
    let native = fd_kitti::depth_io::read_depth_npy(&path)?;
    let [h, w] = dataset.config().input_hw;
    let small =
        resize_bilinear_cv2(&native, ImageSize::new(w, h)).map_err(|e| TrainError::Sample {
            index: sample.index,
            frame: path.display().to_string(),
            reason: e.to_string(),
        })?;
    Ok(if sample.flipped {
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
    Loader::start_with(
        dataset,
        batches,
        "fd-refine",
        move |ds, i| {
            let s = ds.sample(i, seed, epoch)?;
            let t = teacher_plane(ds, &teacher_dir, &s)?;
            Ok((s, t))
        },
        |cfg, pairs| {
            let [h, w] = cfg.input_hw.map(|d| d as i64);
            let (samples, planes): (Vec<_>, Vec<_>) = pairs.into_iter().unzip();
            let batch = collate(&samples, cfg)?;
            let teacher =
                Tensor::from_slice(&planes.concat()).view([samples.len() as i64, 1, h, w]);
            Ok((batch, teacher))
        },
    )
}

/// The training frames that have a teacher; missing ones are an error under
/// `require_all_teachers`, else left out with a warning.
fn frames_with_teachers(cfg: &RefineRunConfig) -> Result<Vec<FrameRef>, TrainError> {
    let all: Vec<FrameRef> = read_split(&cfg.train_split)?.frames().cloned().collect();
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
    let device = fd_nn::parse_device(&cfg.device)?;
    if cfg.torch_threads > 0 {
        tch::set_num_threads(cfg.torch_threads as i32);
    }
    // Held to the end of the run: a second run into the same folder is refused.
    let _lock = fd_kitti::lock::FolderLock::acquire(&cfg.out_dir)?;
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
    let data = data_config_for(&stage1.meta, &cfg.data);
    let raw = KittiRaw::new(&cfg.data_dir);
    let frames = frames_with_teachers(cfg)?;
    let dataset = Arc::new(TrainDataset::new(raw.clone(), frames, data.clone())?);
    let val = select_val_frames(
        cfg.val_split.as_deref(),
        &cfg.train_split,
        cfg.val_max_frames,
    )?;
    let settings = LoopSettings::new(
        &cfg.out_dir,
        cfg.seed,
        &cfg.optim,
        dataset.len(),
        "samples with a teacher",
        cfg.val_every,
        cfg.checkpoint_every,
    )?;

    let model = initial_refine_model(&stage1, &cfg.loss, cfg.seed)?;
    let arch = model.nets.arch;
    drop(stage1.model);
    let mut params = BTreeMap::new();
    for (k, v) in model.vs.variables() {
        if is_refine_var(&k) {
            params.insert(k, v);
        } else {
            let _ = v.set_requires_grad(false);
        }
    }
    let mut opt = Adam::new(params, settings.schedule.lr);
    let mut state = RefineState::new(cfg);
    let mut last_checkpoint = None;
    if cfg.resume {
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
            cfg.train_split.display().to_string(),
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

    fn loader(
        &self,
        batches: Vec<Vec<usize>>,
        epoch: u64,
    ) -> Result<Loader<(TrainBatch, Tensor)>, TrainError> {
        stage2_loader(
            self.dataset.clone(),
            self.cfg.teacher_dir.clone(),
            batches,
            self.cfg.seed,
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
            self.cfg.val_gt,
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
            self.cfg.keep_checkpoints,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Kind;

    #[test]
    fn official_distillation_weight_and_mask() {
        let cfg = RefineLossConfig::default();
        let d = Tensor::full([1, 1, 2, 2], 10.0, (Kind::Float, Device::Cpu));
        // Three pixels within the 2 m gate (one 1.5 m off), one outside it.
        let g = Tensor::from_slice(&[10.0f32, 10.0, 11.5, 20.0]).view([1, 1, 2, 2]);
        let (v, n) = lidar_si_loss(&d, &g, &cfg.distill_config(true));
        assert_eq!(n, 3);
        let e = [0.0f64, 0.0, (10.0f64 / 11.5).ln()];
        let m = e.iter().sum::<f64>() / 3.0;
        let m2 = e.iter().map(|x| x * x).sum::<f64>() / 3.0;
        let want = 0.08 * (m2 - 0.3 * m * m).sqrt();
        assert!((v.double_value(&[]) - want).abs() < 1e-6, "{v:?} vs {want}");
        let (_, n_open) = lidar_si_loss(&d, &g, &cfg.distill_config(false));
        assert_eq!(n_open, 4);
    }

    #[test]
    fn config_json_round_trips_and_rejects_unknown_keys() {
        let cfg = RefineRunConfig::default();
        let j = serde_json::to_string(&cfg).unwrap();
        assert_eq!(serde_json::from_str::<RefineRunConfig>(&j).unwrap(), cfg);
        assert!(serde_json::from_str::<RefineRunConfig>(r#"{"teacher": "x"}"#).is_err());
    }
}
