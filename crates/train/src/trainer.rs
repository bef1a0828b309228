//! The stage-1 trainer: Adam with the official schedule derived from the batch size, seeded
//! runs, a step loop with a progress callback, validation on a held-out split, atomic
//! checkpoints every N steps and every epoch, exact resume (weights, Adam moments, step), a NaN
//! stop, a CSV loss log, a JSONL validation log and a loss-curve PNG.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use fd_geom::{ImageSize, PdrWindow};
use fd_kitti::completion::{CompletionDataset, CompletionFrame, CompletionSet, KITTI_CROP};
use fd_kitti::split::read_split;
use fd_kitti::{FrameRef, KittiRaw};
use fd_nn::checkpoint::{Provenance, Stage};
use fd_nn::{Architecture, Backbone, CheckpointMeta, Fusion, FusionModel, LidarInput};

use crate::adam::Adam;
use crate::batch::TrainBatch;
use crate::data::{DataConfig, Loader, TrainDataset};
use crate::eval::{evaluate, evaluate_completion_with, predict_disparity, EvalSummary, GtSource};
use crate::losses::{LossConfig, LossTerms};
use crate::stage1::stage1_forward;
use crate::steps::{run_step_loop, LoopSettings, StepStage};
use crate::warp::GridConvention;
use crate::TrainError;

/// Network settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// ResNet depth.
    pub backbone: Backbone,
    /// Where the LiDAR enters the depth network.
    pub fusion: Fusion,
    /// PoseNet also gets the PDR pair.
    pub pose_pdr: bool,
    /// torchvision ImageNet ResNet `.pth` to initialise the encoders from.
    pub imagenet: Option<PathBuf>,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            backbone: Backbone::ResNet18,
            fusion: Fusion::Feature,
            pose_pdr: true,
            imagenet: None,
        }
    }
}

impl ModelConfig {
    /// The stage-1 architecture (no RefineNet).
    pub fn architecture(&self) -> Architecture {
        Architecture {
            backbone: self.backbone,
            fusion: self.fusion,
            pose: true,
            pose_pdr: self.pose_pdr,
            refine: false,
        }
    }
}

/// Optimiser settings; the schedule is derived from the batch size unless overridden.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimConfig {
    /// Samples per step (official default 5; the paper uses 8).
    pub batch_size: usize,
    /// Override of 136 // bs.
    pub epochs: Option<u64>,
    /// Override of 1e-4·bs/8.
    pub lr: Option<f64>,
    /// Override of int(80/bs) (epochs between ×0.1 decays).
    pub lr_step_epochs: Option<u64>,
    /// Stop after this many optimiser steps in total (None = the whole schedule).
    pub max_steps: Option<u64>,
}

impl Default for OptimConfig {
    fn default() -> Self {
        Self {
            batch_size: 5,
            epochs: None,
            lr: None,
            lr_step_epochs: None,
            max_steps: None,
        }
    }
}

/// The derived schedule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Schedule {
    /// Number of epochs.
    pub epochs: u64,
    /// Initial learning rate.
    pub lr: f64,
    /// StepLR period in epochs.
    pub lr_step_epochs: u64,
    /// StepLR factor (0.1).
    pub lr_gamma: f64,
}

impl Schedule {
    /// Learning rate during `epoch` (0-based).
    pub fn lr_at(&self, epoch: u64) -> f64 {
        self.lr
            * self
                .lr_gamma
                .powi((epoch / self.lr_step_epochs.max(1)) as i32)
    }
}

impl OptimConfig {
    /// epochs = 136 // bs, lr = 1e-4·bs/8, ×0.1 every int(80/bs) epochs (reference §10.1).
    pub fn schedule(&self) -> Schedule {
        let bs = self.batch_size.max(1) as u64;
        Schedule {
            epochs: self.epochs.unwrap_or((136 / bs).max(1)),
            lr: self.lr.unwrap_or(1e-4 * bs as f64 / 8.0),
            lr_step_epochs: self.lr_step_epochs.unwrap_or((80 / bs).max(1)),
            lr_gamma: 0.1,
        }
    }
}

/// Depth-completion training: the KITTI depth-completion layout instead of split files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CompletionTraining {
    /// The completion root (`data_depth_velodyne/`, `data_depth_annotated/`, `depth_selection/`);
    /// RGB and calibration come from [`RunConfig::data_dir`] (KITTI raw).
    pub root: PathBuf,
    /// Bottom-centre crop `[height, width]` of every frame (the benchmark's 352×1216).
    pub crop_hw: [usize; 2],
}

impl Default for CompletionTraining {
    fn default() -> Self {
        Self {
            root: PathBuf::new(),
            crop_hw: [KITTI_CROP.height, KITTI_CROP.width],
        }
    }
}

impl CompletionTraining {
    /// The crop as a size.
    pub fn crop(&self) -> ImageSize {
        ImageSize::new(self.crop_hw[1], self.crop_hw[0])
    }
}

/// One training run. `Default` is the official stage-1 run (paths empty).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// KITTI raw root.
    pub data_dir: PathBuf,
    /// Training split file.
    pub train_split: PathBuf,
    /// Held-out validation split (never the test split); None = no validation.
    pub val_split: Option<PathBuf>,
    /// Where checkpoints and logs go.
    pub out_dir: PathBuf,
    /// Data pipeline.
    pub data: DataConfig,
    /// Networks.
    pub model: ModelConfig,
    /// Optimiser.
    pub optim: OptimConfig,
    /// Losses.
    pub loss: LossConfig,
    /// View-synthesis sampling convention.
    pub grid: GridConvention,
    /// Seed of weights init, data order, augmentation and the tie-break noise.
    pub seed: u64,
    /// `cpu`, `cuda` or `cuda:N`.
    pub device: String,
    /// Checkpoint every this many steps (0 = only at epoch ends).
    pub checkpoint_every: u64,
    /// Validate every this many steps (0 = only at epoch ends).
    pub val_every: u64,
    /// At most this many validation frames (evenly spaced over the split; 0 = all).
    pub val_max_frames: usize,
    /// Validation GT.
    pub val_gt: GtSource,
    /// Continue from the newest checkpoint in `out_dir` if there is one.
    pub resume: bool,
    /// libtorch intra-op threads (0 = libtorch's default).
    pub torch_threads: usize,
    /// Keep only the newest this many checkpoints (0 = all). Each holds the networks and the
    /// Adam moments: about 0.5 GB for ResNet-18 stage 1.
    pub keep_checkpoints: usize,
    /// Depth-completion mode: train on the layout's `train` drives (the full projected scan as
    /// the LiDAR input, `train_split` optional and then a filter), validate on its val
    /// selection (`val_split` is not used).
    pub completion: Option<CompletionTraining>,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            data_dir: PathBuf::new(),
            train_split: PathBuf::new(),
            val_split: None,
            out_dir: PathBuf::from("runs/stage1"),
            data: DataConfig::default(),
            model: ModelConfig::default(),
            optim: OptimConfig::default(),
            loss: LossConfig::default(),
            grid: GridConvention::default(),
            seed: 0,
            device: "cpu".into(),
            checkpoint_every: 1000,
            val_every: 2000,
            val_max_frames: 200,
            val_gt: GtSource::Velodyne,
            resume: false,
            torch_threads: 0,
            keep_checkpoints: 3,
            completion: None,
        }
    }
}

impl RunConfig {
    /// Reads a JSON config (unknown keys are errors).
    pub fn from_json_file(path: &Path) -> Result<Self, TrainError> {
        let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
        serde_json::from_slice(&bytes).map_err(|e| TrainError::json(path.display(), e))
    }
}

/// What the progress callback sees after every step.
#[derive(Debug, Clone, Serialize)]
pub struct StepReport {
    /// Optimiser steps done.
    pub step: u64,
    /// Total steps of the run.
    pub total_steps: u64,
    /// Current epoch (0-based).
    pub epoch: u64,
    /// Learning rate used.
    pub lr: f64,
    /// Total loss of this step.
    pub loss: f64,
    /// Named loss terms.
    pub terms: Vec<(String, f64)>,
    /// Training throughput over the run so far.
    pub samples_per_s: f64,
    /// Estimated seconds left.
    pub eta_s: f64,
    /// Validation result, when one ran after this step.
    pub val: Option<EvalSummary>,
    /// Checkpoint written after this step.
    pub checkpoint: Option<PathBuf>,
}

/// What a finished run returns.
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    /// Steps done in total (including before a resume).
    pub steps: u64,
    /// Steps done by this call.
    pub steps_this_run: u64,
    /// The newest checkpoint.
    pub last_checkpoint: Option<PathBuf>,
    /// Last validation.
    pub last_val: Option<EvalSummary>,
    /// Mean training throughput of this call.
    pub samples_per_s: f64,
    /// Whether the callback stopped the run early.
    pub stopped_by_callback: bool,
}

pub use crate::steps::RunState;

/// Stage-1 resume state stored next to each checkpoint.
pub type TrainState = RunState<RunConfig>;

pub(crate) const OPTIMIZER_FILE: &str = "optimizer.safetensors";
pub(crate) const STATE_FILE: &str = "train_state.json";
use fd_nn::checkpoint::LATEST_FILE;

/// The checkpoint folder of the run.
pub fn checkpoints_dir(out_dir: &Path) -> PathBuf {
    out_dir.join("checkpoints")
}

/// The newest complete checkpoint of a run (named by `checkpoints/LATEST`).
pub fn latest_checkpoint(out_dir: &Path) -> Option<PathBuf> {
    let dir = checkpoints_dir(out_dir);
    let name = std::fs::read_to_string(dir.join(LATEST_FILE)).ok()?;
    let p = dir.join(name.trim());
    p.join(STATE_FILE).is_file().then_some(p)
}

pub(crate) fn write_file_atomic(path: &Path, bytes: &[u8]) -> Result<(), TrainError> {
    fd_kitti::atomic::write_bytes_atomic(path, bytes)?;
    Ok(())
}

/// Writes a checkpoint folder `checkpoints/step_NNNNNNNN` of `out_dir` atomically (weights +
/// `meta`, the optimiser moments, the resume state `state_json`): everything goes into a temp
/// folder that is renamed into place, then `LATEST` is replaced. With `keep > 0` only the
/// newest `keep` checkpoint folders are kept afterwards.
pub(crate) fn write_checkpoint(
    out_dir: &Path,
    step: u64,
    model: &FusionModel,
    meta: &CheckpointMeta,
    opt: &Adam,
    state_json: &[u8],
    keep: usize,
) -> Result<PathBuf, TrainError> {
    let root = checkpoints_dir(out_dir);
    std::fs::create_dir_all(&root).map_err(|e| TrainError::io(&root, e))?;
    let name = format!("step_{step:08}");
    let final_dir = root.join(&name);
    let tmp = root.join(format!(".{name}.tmp{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| TrainError::io(&tmp, e))?;
    }
    model.save_checkpoint(&tmp, meta)?;
    opt.save(&tmp.join(OPTIMIZER_FILE))?;
    write_file_atomic(&tmp.join(STATE_FILE), state_json)?;
    if final_dir.exists() {
        std::fs::remove_dir_all(&final_dir).map_err(|e| TrainError::io(&final_dir, e))?;
    }
    std::fs::rename(&tmp, &final_dir).map_err(|e| TrainError::io(&final_dir, e))?;
    write_file_atomic(&root.join(LATEST_FILE), name.as_bytes())?;
    if keep > 0 {
        prune_checkpoints(&root, keep)?;
    }
    Ok(final_dir)
}

/// Removes all but the newest `keep` `step_*` folders of `root` (names sort by step).
fn prune_checkpoints(root: &Path, keep: usize) -> Result<(), TrainError> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
        .map_err(|e| TrainError::io(root, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_dir()
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("step_"))
        })
        .collect();
    dirs.sort();
    let n = dirs.len().saturating_sub(keep);
    for d in &dirs[..n] {
        std::fs::remove_dir_all(d).map_err(|e| TrainError::io(d, e))?;
    }
    Ok(())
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
    meta.preprocessing.pdr_mode = state.config.data.pdr_mode;
    meta.preprocessing.beams = state.config.data.beams.clone();
    meta.preprocessing.lidar_alignment = state.config.data.lidar_alignment;
    meta.preprocessing.metres_per_unit = state.config.loss.lidar.metres_per_unit();
    meta.preprocessing.resize = state.config.data.resize;
    meta.preprocessing.lidar_input = if state.config.completion.is_some() {
        LidarInput::FullScan
    } else {
        state.config.data.lidar_input
    };
    // The window the data pipeline used: without an explicit one, the official window scaled
    // to the input size (not the 192×640 default of the metadata type).
    meta.preprocessing.pdr_window = state
        .config
        .data
        .pdr_window
        .unwrap_or_else(|| PdrWindow::official_for(ImageSize::new(input_hw[1], input_hw[0])));
    meta.provenance = Some(Provenance {
        kind: "trained".into(),
        sources: vec![match &state.config.completion {
            Some(c) => format!("KITTI depth completion {} (train)", c.root.display()),
            None => state.config.train_split.display().to_string(),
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
        state.config.keep_checkpoints,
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
        return Ok(ValSet::Raw(select_val_frames(
            cfg.val_split.as_deref(),
            &cfg.train_split,
            cfg.val_max_frames,
        )?));
    };
    let ds = CompletionDataset::new(&c.root, &cfg.data_dir);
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
    let n = cfg.val_max_frames;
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

/// The validation frames: at most `n` (0 = all) evenly spaced frames of `val_split`, which must
/// not be the training split.
pub(crate) fn select_val_frames(
    val_split: Option<&Path>,
    train_split: &Path,
    n: usize,
) -> Result<Vec<FrameRef>, TrainError> {
    let Some(path) = val_split else {
        return Ok(Vec::new());
    };
    if path == train_split {
        return Err(TrainError::Config(
            "the validation split must be held out, not the training split".into(),
        ));
    }
    let all: Vec<FrameRef> = read_split(path)?.frames().cloned().collect();
    if n == 0 || all.len() <= n {
        return Ok(all);
    }
    Ok((0..n).map(|i| all[i * all.len() / n].clone()).collect())
}

/// Runs (or resumes) stage-1 training. `progress` is called after every step and may stop the
/// run with `ControlFlow::Break` (nothing more is written then, as after a crash).
pub fn train(
    cfg: &RunConfig,
    progress: &mut dyn FnMut(&StepReport) -> ControlFlow<()>,
) -> Result<TrainSummary, TrainError> {
    cfg.validate()?;
    let device = fd_nn::parse_device(&cfg.device)?;
    if cfg.torch_threads > 0 {
        tch::set_num_threads(cfg.torch_threads as i32);
    }
    // Held to the end of the run: a second run into the same folder is refused.
    let _lock = fd_kitti::lock::FolderLock::acquire(&cfg.out_dir)?;
    let raw = KittiRaw::new(&cfg.data_dir);
    let dataset = Arc::new(match &cfg.completion {
        None => TrainDataset::from_split_file(raw.clone(), &cfg.train_split, cfg.data.clone())?,
        Some(c) => {
            let only: Option<Vec<FrameRef>> = if cfg.train_split.as_os_str().is_empty() {
                None
            } else {
                Some(read_split(&cfg.train_split)?.frames().cloned().collect())
            };
            TrainDataset::completion(
                CompletionDataset::new(&c.root, &cfg.data_dir),
                c.crop(),
                only.as_deref(),
                cfg.data.clone(),
            )?
        }
    });
    let val = val_set(cfg)?;
    let settings = LoopSettings::new(
        &cfg.out_dir,
        cfg.seed,
        &cfg.optim,
        dataset.len(),
        "samples",
        cfg.val_every,
        cfg.checkpoint_every,
    )?;

    tch::manual_seed(cfg.seed as i64);
    let mut model = FusionModel::new(cfg.model.architecture(), device);
    if let Some(p) = &cfg.model.imagenet {
        model.load_imagenet(p)?;
    }
    let params = crate::adam::trainable(&model.vs);
    let mut opt = Adam::new(params, settings.schedule.lr);
    let mut state = TrainState::new(cfg);
    let mut last_checkpoint = None;
    if cfg.resume {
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

    fn loader(
        &self,
        batches: Vec<Vec<usize>>,
        epoch: u64,
    ) -> Result<Loader<TrainBatch>, TrainError> {
        Loader::start(self.dataset.clone(), batches, self.cfg.seed, epoch)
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
            ValSet::Raw(frames) => {
                evaluate(nets, self.raw, frames, &cfg.data, cfg.val_gt, mpu, device)?
            }
            ValSet::Completion { ds, frames, crop } => evaluate_completion_with(
                &|f| predict_disparity(nets, f, device),
                ds,
                frames,
                *crop,
                &cfg.data,
                mpu,
            )?,
        }))
    }

    fn checkpoint(&mut self, opt: &Adam, state: &TrainState) -> Result<PathBuf, TrainError> {
        save_checkpoint(self.model, opt, state, self.cfg.data.input_hw)
    }
}

/// The CSV loss log (`log.csv`: step, epoch, lr, total, then the named terms) and the loss
/// curve. Rows are appended as they are written, so a long run does not rewrite its whole log;
/// on resume the file is rewritten once without the rows past the resumed step (those steps are
/// redone), and a last line cut off by a crash is dropped.
#[derive(Debug)]
pub(crate) struct LossLog {
    path: PathBuf,
    rows: Vec<String>,
    curve: Vec<(u64, f64)>,
    /// Rows already in the file (a header counts as a row).
    written: usize,
}

impl LossLog {
    /// Reads `out_dir/log.csv` if there is one, keeping the rows up to `step`.
    pub(crate) fn open(out_dir: &Path, step: u64) -> Result<Self, TrainError> {
        let path = out_dir.join("log.csv");
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        let mut rows: Vec<String> = text.lines().map(str::to_owned).collect();
        let cut_off = !text.is_empty() && !text.ends_with('\n');
        if cut_off {
            rows.pop();
        }
        let before = rows.len();
        rows.retain(|r| {
            r.split(',')
                .next()
                .and_then(|s| s.parse::<u64>().ok())
                .is_none_or(|s| s <= step)
        });
        if cut_off || rows.len() != before {
            write_lines(&path, &rows)?;
        }
        let curve = rows
            .iter()
            .filter_map(|r| {
                let mut it = r.split(',');
                let s = it.next()?.parse().ok()?;
                let _epoch = it.next()?;
                let _lr = it.next()?;
                Some((s, it.next()?.parse().ok()?))
            })
            .collect();
        Ok(Self {
            path,
            written: rows.len(),
            rows,
            curve,
        })
    }

    /// Adds the row of one step; `terms[0]` is the total (already in `loss`).
    pub(crate) fn push(
        &mut self,
        step: u64,
        epoch: u64,
        lr: f64,
        loss: f64,
        terms: &[(String, f64)],
    ) {
        if self.rows.is_empty() {
            let mut header = "step,epoch,lr,total".to_owned();
            for (k, _) in terms.iter().skip(1) {
                header.push(',');
                header.push_str(k);
            }
            self.rows.push(header);
        }
        let mut row = format!("{step},{epoch},{lr:e},{loss}");
        for (_, v) in terms.iter().skip(1) {
            row.push_str(&format!(",{v}"));
        }
        self.rows.push(row);
        self.curve.push((step, loss));
    }

    /// Appends the rows not yet in the file, in one write.
    pub(crate) fn write(&mut self) -> Result<(), TrainError> {
        if self.written == self.rows.len() {
            return Ok(());
        }
        let mut text = String::new();
        for r in &self.rows[self.written..] {
            text.push_str(r);
            text.push('\n');
        }
        append_text(&self.path, &text)?;
        self.written = self.rows.len();
        Ok(())
    }

    /// Final write of the CSV and the loss-curve PNG in `out_dir`.
    pub(crate) fn finish(&mut self, out_dir: &Path) -> Result<(), TrainError> {
        self.write()?;
        if let Err(e) = plot_loss_curve(&self.curve, &out_dir.join("loss_curve.png")) {
            tracing::warn!("loss curve: {e}");
        }
        Ok(())
    }
}

pub(crate) fn append_line(path: &Path, line: &str) -> Result<(), TrainError> {
    append_text(path, &format!("{line}\n"))
}

/// Appends `text` to `path` (created if absent) in one write.
fn append_text(path: &Path, text: &str) -> Result<(), TrainError> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| TrainError::io(path, e))?;
    f.write_all(text.as_bytes())
        .map_err(|e| TrainError::io(path, e))
}

/// Replaces `path` atomically with `rows`, one per line.
fn write_lines(path: &Path, rows: &[String]) -> Result<(), TrainError> {
    let mut text = String::new();
    for r in rows {
        text.push_str(r);
        text.push('\n');
    }
    write_file_atomic(path, text.as_bytes())
}

/// Draws the loss curve (log-free, min–max scaled) as a 640×320 PNG.
pub fn plot_loss_curve(points: &[(u64, f64)], path: &Path) -> Result<(), TrainError> {
    let (w, h) = (640u32, 320u32);
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let finite: Vec<_> = points.iter().filter(|(_, v)| v.is_finite()).collect();
    if finite.len() >= 2 {
        let (s0, s1) = (finite[0].0 as f64, finite[finite.len() - 1].0 as f64);
        let lo = finite.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
        let hi = finite.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
        let span = (hi - lo).max(1e-12);
        let margin = 10.0;
        let to_px = |s: u64, v: f64| {
            let x = margin + (s as f64 - s0) / (s1 - s0).max(1.0) * (w as f64 - 2.0 * margin);
            let y = margin + (hi - v) / span * (h as f64 - 2.0 * margin);
            (x, y)
        };
        for pair in finite.windows(2) {
            let (a, b) = (to_px(pair[0].0, pair[0].1), to_px(pair[1].0, pair[1].1));
            let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
            for i in 0..=n {
                let t = i as f64 / n as f64;
                let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
                if x >= 0.0 && y >= 0.0 && (x as u32) < w && (y as u32) < h {
                    img.put_pixel(x as u32, y as u32, image::Rgb([200, 30, 30]));
                }
            }
        }
    }
    let mut bytes = Vec::new();
    image::DynamicImage::ImageRgb8(img)
        .write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .map_err(|cause| TrainError::ImageEncode {
            path: path.to_path_buf(),
            cause,
        })?;
    write_file_atomic(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_loss_log_appends_and_a_resume_drops_later_and_cut_off_rows() {
        let dir = tempfile::tempdir().unwrap();
        let terms = |v: f64| vec![("total".to_owned(), v), ("smooth/0".to_owned(), v / 10.0)];
        let mut log = LossLog::open(dir.path(), 0).unwrap();
        for step in 1..=3 {
            log.push(step, 0, 1e-4, step as f64, &terms(step as f64));
            log.write().unwrap();
        }
        let path = dir.path().join("log.csv");
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 4, "{text}");
        assert!(
            text.starts_with("step,epoch,lr,total,smooth/0\n1,0,"),
            "{text}"
        );
        // A crash in the middle of appending step 4's row, then a resume from step 2.
        std::fs::write(&path, format!("{text}4,0,1e-4,4.")).unwrap();
        let mut log = LossLog::open(dir.path(), 2).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 3, "{text}");
        log.push(3, 0, 1e-4, 30.0, &terms(30.0));
        log.finish(dir.path()).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let last = text.lines().last().unwrap();
        assert!(last.starts_with("3,0,") && last.contains(",30,"), "{text}");
        assert_eq!(text.lines().count(), 4, "{text}");
        assert!(dir.path().join("loss_curve.png").is_file());
    }

    #[test]
    fn official_schedule_from_batch_size() {
        let s8 = OptimConfig {
            batch_size: 8,
            ..OptimConfig::default()
        }
        .schedule();
        assert_eq!((s8.epochs, s8.lr_step_epochs), (17, 10));
        assert!((s8.lr - 1e-4).abs() < 1e-12);
        let s5 = OptimConfig::default().schedule();
        assert_eq!((s5.epochs, s5.lr_step_epochs), (27, 16));
        assert!((s5.lr - 6.25e-5).abs() < 1e-12);
        assert!((s5.lr_at(16) - 6.25e-6).abs() < 1e-15);
        assert_eq!(s5.lr_at(15), s5.lr);
    }

    #[test]
    fn config_json_round_trips_and_rejects_unknown_keys() {
        let cfg = RunConfig::default();
        let j = serde_json::to_string(&cfg).unwrap();
        let back: RunConfig = serde_json::from_str(&j).unwrap();
        assert_eq!(back, cfg);
        assert!(serde_json::from_str::<RunConfig>(r#"{"batchsize": 3}"#).is_err());
        let partial: RunConfig = serde_json::from_str(r#"{"optim": {"batch_size": 8}}"#).unwrap();
        assert_eq!(partial.optim.schedule().epochs, 17);
    }
}
