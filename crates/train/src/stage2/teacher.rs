//! Stage-2 distillation targets, the "enhanced depth" (reference §9): the frozen stage-1
//! model's fused prediction in metres, corrected by GDC with the frame's sparse LiDAR at the
//! native image resolution, cached as one `.npy` per frame.
//!
//! Two deliberate differences from the official `inf_gdc.py`: a right-camera frame is lifted
//! with the right camera's own `P_rect_03` and gets the LiDAR projected into that camera (the
//! reference uses camera 2 for both sides, displacing the anchors by the stereo disparity), and
//! the LiDAR map holds camera z, the depth GDC's lifting assumes (the reference passes velodyne
//! x, ≈ 0.27 m more; [`TeacherConfig::lidar_depth`] restores it).

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use tch::Device;

use fd_gdc::{correct, GdcCalib, GdcParams, GdcStatus};
use fd_geom::{project_velodyne, BeamSampler, DepthKind, DepthMap, ProjectionOptions};
use fd_kitti::split::read_split;
use fd_kitti::{FrameRef, KittiRaw};
use fd_metrics::{depth_from_disparity, Crop};
use fd_nn::checkpoint::Stage;
use fd_nn::{CheckpointMeta, FusionModel};

use crate::data::{DataConfig, ResizeFilter};
use crate::eval::{load_eval_frame, predict_disparity, EvalFrame};
use crate::run::checkpoint::write_file_atomic;
use crate::TrainError;

/// A loaded stage-1 model: networks, metadata and where they came from.
#[derive(Debug)]
pub struct Stage1Model {
    /// The networks (evaluated in eval mode only).
    pub model: FusionModel,
    /// Its metadata (preprocessing, metres per network depth unit).
    pub meta: CheckpointMeta,
    /// The checkpoint folder.
    pub dir: PathBuf,
    /// The device the networks live on.
    pub device: Device,
}

impl Stage1Model {
    /// Loads one of our checkpoints or an official weights folder ([`FusionModel::load_any`]).
    pub fn load(dir: &Path, device: Device) -> Result<Self, TrainError> {
        let (model, meta) = FusionModel::load_any(dir, device)?;
        Ok(Self {
            model,
            meta,
            dir: dir.to_owned(),
            device,
        })
    }

    /// The data settings the model was trained with: `base` (augmentation, workers) with the
    /// input size, RGB filter and LiDAR preprocessing of the metadata.
    pub fn data_config(&self, base: &DataConfig) -> DataConfig {
        data_config_for(&self.meta, base)
    }
}

/// `base` with the input size and LiDAR preprocessing (beams, alignment, PDR) of `meta`.
pub fn data_config_for(meta: &CheckpointMeta, base: &DataConfig) -> DataConfig {
    let p = &meta.preprocessing;
    DataConfig {
        input_hw: meta.input_hw,
        beams: p.beams.clone(),
        lidar_input: p.lidar_input,
        resize: p.resize,
        lidar_alignment: p.lidar_alignment,
        pdr_mode: p.pdr_mode,
        pdr_window: Some(p.pdr_window),
        ..base.clone()
    }
}

/// Teacher settings; `Default` is the reference's teacher with the corrections of the module
/// docs.
#[derive(Debug, Clone, PartialEq)]
pub struct TeacherConfig {
    /// GDC parameters (default: FusionDepth's 4-beam preset).
    pub gdc: GdcParams,
    /// Median-scale the metric prediction to the LiDAR (Garg crop, 1e‑3 < d < 80) before GDC,
    /// as the reference does.
    pub median_scale: bool,
    /// Depth stored in the LiDAR map given to GDC (camera z; velodyne x is the reference's).
    pub lidar_depth: DepthKind,
    /// Recompute frames that are already cached.
    pub overwrite: bool,
    /// Run GDC on libtorch tensors on this device (`fd_gdc_torch`) instead of the Rust solver
    /// on the CPU (`None`).
    pub gdc_device: Option<tch::Device>,
    /// The part of the frames this job does (the frames at positions K modulo N); parts of one
    /// split share the cache folder, each frame's file being its own.
    pub shard: fd_kitti::Shard,
}

impl Default for TeacherConfig {
    fn default() -> Self {
        Self {
            gdc: GdcParams::fusiondepth_beams(),
            median_scale: true,
            lidar_depth: DepthKind::CameraZ,
            overwrite: false,
            gdc_device: None,
            shard: fd_kitti::Shard::ALL,
        }
    }
}

/// The teacher of one frame, at the native image size.
#[derive(Debug, Clone)]
pub struct TeacherFrame {
    /// Stage-1 depth in metres (× metres per unit, × the LiDAR ratio when median-scaled).
    pub prediction_m: DepthMap,
    /// The sparse LiDAR given to GDC (m, 0 = no return).
    pub lidar_m: DepthMap,
    /// The corrected depth (m): the distillation target.
    pub enhanced_m: DepthMap,
    /// median(LiDAR)/median(prediction) applied, when median scaling is on.
    pub lidar_ratio: Option<f32>,
    /// Whether GDC solved or passed the prediction through.
    pub status: GdcStatus,
    /// CG iterations.
    pub cg_iterations: usize,
    /// LiDAR pixels that anchored the solve.
    pub anchors: usize,
    /// Seconds spent reading the frame and running the network.
    pub net_s: f64,
    /// Seconds spent in GDC.
    pub gdc_s: f64,
}

fn frame_name(f: &FrameRef) -> String {
    format!("{} {} {:?}", f.drive.folder(), f.frame, f.camera)
}

fn frame_err(f: &FrameRef, reason: impl std::fmt::Display) -> TrainError {
    TrainError::Sample {
        index: 0,
        frame: frame_name(f),
        reason: reason.to_string(),
    }
}

/// The teacher of `frame`: fused stage-1 prediction (eval mode, no flip) → scaled disparity
/// resized (cv2 bilinear) to the native size → depth × metres per unit → optional LiDAR median
/// scaling → GDC with the frame camera's own `P_rect` and the beam-sampled LiDAR.
pub fn teacher_frame(
    stage1: &Stage1Model,
    raw: &KittiRaw,
    frame: &FrameRef,
    data: &DataConfig,
    sampler: &BeamSampler,
    cfg: &TeacherConfig,
) -> Result<TeacherFrame, TrainError> {
    let t0 = Instant::now();
    let input = load_eval_frame(raw, frame, data, sampler)?;
    let disp = predict_disparity(&stage1.model.nets, &input, stage1.device)?;
    let native = input.native_size;
    let mpu = stage1.meta.preprocessing.metres_per_unit as f32;
    let mut prediction_m =
        depth_from_disparity(&disp, native, mpu).map_err(|e| frame_err(frame, e))?;
    let lidar_m = native_lidar(raw, frame, &input, sampler, cfg.lidar_depth)?;
    let net_s = t0.elapsed().as_secs_f64();
    let lidar_ratio = if cfg.median_scale {
        let ratio = lidar_median_ratio(&prediction_m, &lidar_m).ok_or_else(|| {
            frame_err(frame, "no LiDAR pixel in the Garg crop for median scaling")
        })?;
        for v in prediction_m.as_mut_slice() {
            *v *= ratio;
        }
        Some(ratio)
    } else {
        None
    };
    let calib = raw.calibration(frame.drive.date())?;
    let cam = calib.camera(frame.camera)?;
    let gdc_calib = GdcCalib::from_matrix(&cam.p_rect).map_err(|e| frame_err(frame, e))?;
    let t1 = Instant::now();
    let out = match cfg.gdc_device {
        None => correct(&prediction_m, &lidar_m, &gdc_calib, &cfg.gdc)
            .map_err(|e| frame_err(frame, format!("GDC: {e}")))?,
        Some(device) => {
            let search = fd_gdc_torch::KnnSearch::for_device(device);
            fd_gdc_torch::correct_on_device(
                device,
                &prediction_m,
                &lidar_m,
                &gdc_calib,
                &cfg.gdc,
                None,
                &search,
            )
            .map_err(|e| frame_err(frame, format!("GDC: {e}")))?
            .0
        }
    };
    let gdc_s = t1.elapsed().as_secs_f64();
    Ok(TeacherFrame {
        anchors: out.masks.anchor_count(),
        cg_iterations: out.cg.iterations,
        status: out.status,
        enhanced_m: out.depth_m,
        prediction_m,
        lidar_m,
        lidar_ratio,
        net_s,
        gdc_s,
    })
}

/// The sampled LiDAR of `frame` at the native size with the requested depth.
fn native_lidar(
    raw: &KittiRaw,
    frame: &FrameRef,
    input: &EvalFrame,
    sampler: &BeamSampler,
    depth: DepthKind,
) -> Result<DepthMap, TrainError> {
    if depth == DepthKind::VeloX {
        return Ok(input.lidar_native_m.clone());
    }
    let calib = raw.calibration(frame.drive.date())?;
    let image_from_velo = calib.image_from_velo(frame.camera)?;
    let scan = raw.read_velodyne(&frame.drive, frame.frame)?;
    let opts = ProjectionOptions {
        depth,
        ..ProjectionOptions::default()
    };
    Ok(project_velodyne(
        &sampler.sample(&scan.cloud),
        &image_from_velo,
        input.native_size,
        &opts,
    )
    .to_depth_map())
}

/// `inf_gdc.py`'s ratio, which is fd-metrics' one LiDAR-median rule with the Garg crop and
/// (1e‑3, 80) m; `None` when no LiDAR pixel qualifies or the ratio is not finite.
fn lidar_median_ratio(pred_m: &DepthMap, lidar_m: &DepthMap) -> Option<f32> {
    let crop = Crop::garg(lidar_m.size());
    let ratio = fd_metrics::lidar_median_ratio(pred_m, lidar_m, &crop, (1e-3, 80.0)).ok()?;
    ratio.is_finite().then_some(ratio)
}

/// Where the teacher of `frame` is cached: `<cache>/<date>/<drive>/image_0X/%010d.npy`
/// (native size, f32 metres).
pub fn teacher_path(cache_dir: &Path, frame: &FrameRef) -> PathBuf {
    cache_dir
        .join(frame.drive.date())
        .join(frame.drive.name())
        .join(frame.camera.folder())
        .join(format!("{:010}.npy", frame.frame))
}

/// Reads the cached teacher of `frame`.
pub fn read_teacher(cache_dir: &Path, frame: &FrameRef) -> Result<DepthMap, TrainError> {
    Ok(fd_kitti::depth_io::read_depth_npy(&teacher_path(
        cache_dir, frame,
    ))?)
}

/// What happened to one frame.
#[derive(Debug, Clone)]
pub enum TeacherOutcome {
    /// Computed and written.
    Generated {
        /// Whether GDC solved.
        status: GdcStatus,
        /// CG iterations.
        cg_iterations: usize,
        /// Anchor pixels.
        anchors: usize,
        /// Median-scaling ratio applied.
        lidar_ratio: Option<f32>,
        /// Seconds for reading + network.
        net_s: f64,
        /// Seconds in GDC.
        gdc_s: f64,
    },
    /// Already cached; skipped.
    Cached,
    /// Failed; the batch goes on.
    Failed(String),
}

/// What the progress callback sees after each frame.
#[derive(Debug)]
pub struct TeacherProgress<'a> {
    /// Frames handled so far (this one included).
    pub done: usize,
    /// Frames in the job.
    pub total: usize,
    /// This frame.
    pub frame: &'a FrameRef,
    /// What happened to it.
    pub outcome: &'a TeacherOutcome,
}

/// The result of [`generate_teacher`].
#[derive(Debug, Clone, Default, Serialize)]
pub struct TeacherSummary {
    /// Frames computed by this call.
    pub generated: usize,
    /// Frames found in the cache.
    pub cached: usize,
    /// Frames that failed, with the reason (`<date>/<drive> <frame> <camera>: reason`).
    pub failed: Vec<String>,
    /// Total seconds reading frames and running the network.
    pub net_s: f64,
    /// Total seconds in GDC.
    pub gdc_s: f64,
    /// Whether the callback stopped the job early.
    pub stopped_by_callback: bool,
}

const CACHE_INFO_FILE: &str = "teacher.json";

/// `teacher.json`: what made the cache, so frames of different teachers are never mixed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CacheInfo {
    stage1_checkpoint: String,
    stage1_step: u64,
    stage1_stage: Stage,
    input_hw: [usize; 2],
    metres_per_unit: f64,
    gdc: String,
    median_scale: bool,
    lidar_depth: String,
    resize: ResizeFilter,
}

impl CacheInfo {
    fn of(stage1: &Stage1Model, cfg: &TeacherConfig) -> Self {
        Self {
            stage1_checkpoint: stage1.dir.display().to_string(),
            stage1_step: stage1.meta.step,
            stage1_stage: stage1.meta.stage,
            input_hw: stage1.meta.input_hw,
            metres_per_unit: stage1.meta.preprocessing.metres_per_unit,
            gdc: format!("{:?}", cfg.gdc),
            median_scale: cfg.median_scale,
            lidar_depth: format!("{:?}", cfg.lidar_depth),
            resize: stage1.meta.preprocessing.resize,
        }
    }
}

fn check_cache_info(cache_dir: &Path, info: &CacheInfo, overwrite: bool) -> Result<(), TrainError> {
    let path = cache_dir.join(CACHE_INFO_FILE);
    if path.is_file() && !overwrite {
        let old: CacheInfo = crate::run::common::read_json(&path)?;
        if &old != info {
            return Err(TrainError::Config(format!(
                "{}: the cache was made by another teacher ({} step {}, GDC {}); use a new \
                 folder or overwrite",
                path.display(),
                old.stage1_checkpoint,
                old.stage1_step,
                old.gdc
            )));
        }
        return Ok(());
    }
    let json = serde_json::to_vec_pretty(info).map_err(|e| TrainError::json("teacher info", e))?;
    write_file_atomic(&path, &json)
}

/// Computes and caches the teacher of every frame in `frames` under `cache_dir` (see
/// [`teacher_path`]). Frames already cached are skipped (the job resumes), a failing frame is
/// reported in the summary by name and the job goes on; `progress` runs after every frame and
/// may stop the job. Each file is written atomically, so an interrupted job leaves no partial
/// file. Errors are returned only for the job as a whole (an unusable cache folder, or a cache
/// made by another teacher).
pub fn generate_teacher(
    stage1: &Stage1Model,
    raw: &KittiRaw,
    frames: &[FrameRef],
    cache_dir: &Path,
    cfg: &TeacherConfig,
    progress: &mut dyn FnMut(&TeacherProgress) -> ControlFlow<()>,
) -> Result<TeacherSummary, TrainError> {
    std::fs::create_dir_all(cache_dir).map_err(|e| TrainError::io(cache_dir, e))?;
    check_cache_info(cache_dir, &CacheInfo::of(stage1, cfg), cfg.overwrite)?;
    let data = stage1.data_config(&DataConfig::default());
    data.validate()?;
    let sampler = BeamSampler::new(data.beams.clone())?;
    let mut summary = TeacherSummary::default();
    let frames: Vec<&FrameRef> = cfg
        .shard
        .select(frames)
        .into_iter()
        .map(|(_, f)| f)
        .collect();
    for (i, &frame) in frames.iter().enumerate() {
        let path = teacher_path(cache_dir, frame);
        let outcome = if path.is_file() && !cfg.overwrite {
            summary.cached += 1;
            TeacherOutcome::Cached
        } else {
            let result = teacher_frame(stage1, raw, frame, &data, &sampler, cfg).and_then(|t| {
                if let Some(dir) = path.parent() {
                    std::fs::create_dir_all(dir).map_err(|e| TrainError::io(dir, e))?;
                }
                fd_kitti::depth_io::write_depth_npy(&path, &t.enhanced_m)?;
                Ok(t)
            });
            match result {
                Ok(t) => {
                    summary.generated += 1;
                    summary.net_s += t.net_s;
                    summary.gdc_s += t.gdc_s;
                    TeacherOutcome::Generated {
                        status: t.status,
                        cg_iterations: t.cg_iterations,
                        anchors: t.anchors,
                        lidar_ratio: t.lidar_ratio,
                        net_s: t.net_s,
                        gdc_s: t.gdc_s,
                    }
                }
                Err(e) => {
                    let msg = match e {
                        TrainError::Sample { reason, .. } => reason,
                        other => other.to_string(),
                    };
                    let line = format!("{}: {msg}", frame_name(frame));
                    tracing::warn!("teacher failed: {line}");
                    summary.failed.push(line.clone());
                    TeacherOutcome::Failed(msg)
                }
            }
        };
        let report = TeacherProgress {
            done: i + 1,
            total: frames.len(),
            frame,
            outcome: &outcome,
        };
        if progress(&report).is_break() {
            summary.stopped_by_callback = true;
            break;
        }
    }
    Ok(summary)
}

/// [`generate_teacher`] for the frames of a split file, loading the stage-1 checkpoint (what a
/// `fusiondepth gdc` command runs).
pub fn generate_teacher_for_split(
    stage1_checkpoint: &Path,
    data_dir: &Path,
    split: &Path,
    cache_dir: &Path,
    cfg: &TeacherConfig,
    device: Device,
    progress: &mut dyn FnMut(&TeacherProgress) -> ControlFlow<()>,
) -> Result<TeacherSummary, TrainError> {
    let stage1 = Stage1Model::load(stage1_checkpoint, device)?;
    let frames: Vec<FrameRef> = read_split(split)?.frames().cloned().collect();
    generate_teacher(
        &stage1,
        &KittiRaw::new(data_dir),
        &frames,
        cache_dir,
        cfg,
        progress,
    )
}
