//! Command-line arguments: the only module that knows clap. Each subcommand's arguments are
//! validated here and handed to `cmd::*` as plain values.

use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

/// FusionDepth: dense metric depth from a monocular camera and a sparse (e.g. 4-beam) LiDAR.
#[derive(Debug, Parser)]
#[command(name = "fusiondepth", version, about, long_about = None)]
pub struct Cli {
    /// More log output (-v info, -vv debug); FUSIONDEPTH_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Generate a synthetic KITTI-format drive (images, velodyne, calib, OXTS, GT depth, splits).
    Synth(SynthArgs),
    /// Sample N LiDAR beams (or N random points) from each velodyne scan of a split.
    Sparsify(SparsifyArgs),
    /// Project LiDAR scans into the image (native or network resolution) for inspection.
    Project(ProjectArgs),
    /// Build the pseudo dense representation (PDR) of each frame of a split.
    Pdr(PdrArgs),
    /// Export ground-truth depth maps of a split (the official `gt_depths` equivalent).
    ExportGt(ExportGtArgs),
    /// Evaluate predicted depth files against ground truth (Eigen or completion metrics).
    Eval(EvalArgs),
    /// Time the LiDAR pre-processing (sparsify + project + PDR) per frame.
    Bench(BenchArgs),
    /// Train stage 1 (DepthNet + PoseNet, self-supervised with sparse LiDAR) on a KITTI split.
    Train(TrainArgs),
    /// Correct a split's depth predictions with its sparse LiDAR by GDC (resumable, parallel).
    Gdc(GdcArgs),
    /// Train stage 2: the RefineNet distilled from the GDC teacher on top of frozen stage-1 nets.
    Refine(RefineArgs),
    /// Dense metric depth (and point clouds) from images + LiDAR scans with a trained model.
    Infer(InferArgs),
    /// Pseudo-LiDAR for 3D detection: depth PNGs and velodyne-frame clouds of a KITTI object split.
    ExportDetection(ExportDetectionArgs),
    /// Run the whole pipeline on a built-in synthetic drive and write images and metrics.
    Demo(DemoArgs),
}

/// Where frames come from: a KITTI raw root plus a split file.
#[derive(Debug, Args, Clone)]
pub struct SplitArgs {
    /// KITTI raw root (holds `<date>/calib_*.txt` and `<date>/<drive>_sync/`).
    #[arg(long)]
    pub data: PathBuf,
    /// Split file with lines `<date>/<drive>_sync <frame> <l|r>`.
    #[arg(long)]
    pub split: PathBuf,
}

/// `synth` arguments.
#[derive(Debug, Args)]
pub struct SynthArgs {
    /// Output folder (becomes a KITTI raw root).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of frames.
    #[arg(long, default_value_t = 40)]
    pub frames: usize,
    /// Random seed (scene layout, textures, LiDAR noise).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Native image width (intrinsics scale with it); default KITTI's 1242.
    #[arg(long)]
    pub width: Option<usize>,
    /// Native image height; default KITTI's 375.
    #[arg(long)]
    pub height: Option<usize>,
    /// Also write the drive in the KITTI depth-completion layout under this folder (train
    /// drives, val, val selection and test set with its hidden GT), for `train
    /// --completion-root`, `infer --completion-root` and `eval --completion-root`.
    #[arg(long)]
    pub completion: Option<PathBuf>,
    /// Crop `WxH` of the completion val selection and test frames (default KITTI's 1216x352,
    /// which needs the default 1242x375 drive).
    #[arg(long, requires = "completion")]
    pub crop: Option<String>,
}

/// A beam set by name or by explicit grid rows.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum BeamPreset {
    /// FusionDepth's released rows 2,7,12,16 (default).
    Fusiondepth,
    /// The paper-era rows 5,7,9,11 (Pseudo-LiDAR++ README).
    Paper,
    /// One beam: row 9.
    One,
    /// Two beams: rows 9,11.
    Two,
    /// Three beams: rows 7,9,11.
    Three,
}

/// `sparsify` arguments.
#[derive(Debug, Args)]
pub struct SparsifyArgs {
    /// Frames to process.
    #[command(flatten)]
    pub split: SplitArgs,
    /// Named beam set.
    #[arg(long, value_enum, default_value_t = BeamPreset::Fusiondepth, conflicts_with_all = ["rows", "random"])]
    pub beams: BeamPreset,
    /// Explicit angular-grid rows (0..63), e.g. `2,7,12,16`.
    #[arg(long, value_delimiter = ',', conflicts_with = "random")]
    pub rows: Option<Vec<usize>>,
    /// Keep about N random points instead of beams (the 1.8·N/#cells rule).
    #[arg(long)]
    pub random: Option<usize>,
    /// Seed for `--random`.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder name inside each drive (official: `4beam`).
    #[arg(long, default_value = "4beam")]
    pub out_folder: String,
}

/// Depth value written for a projected point.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum DepthKindArg {
    /// Camera z (the network input and training target convention).
    #[value(alias = "camera_z")]
    CameraZ,
    /// Velodyne x (the official evaluation GT convention).
    #[value(alias = "velo_x")]
    VeloX,
}

/// Pixel rounding convention.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum PixelArg {
    /// round-half-even then −1 (KITTI devkit / official; default).
    Devkit,
    /// round-half-even, no shift (geometrically centred).
    Centered,
}

/// LiDAR map alignment at network resolution.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum AlignmentArg {
    /// Official: pad to 2× network size, then 2×2 max-pool (misaligned by up to ~9.5 px).
    Pad,
    /// Scale pixel coordinates with the image resize (aligned with the resized RGB).
    Aligned,
}

/// Output format of maps.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum MapFormat {
    /// KITTI depth PNG (uint16, metres × 256).
    Png16,
    /// `.npy` float32.
    Npy,
    /// Colour-mapped PNG for looking at.
    Color,
}

/// `project` arguments.
#[derive(Debug, Args)]
pub struct ProjectArgs {
    /// Frames to process.
    #[command(flatten)]
    pub split: SplitArgs,
    /// LiDAR folder inside each drive (`velodyne_points` or a sparsified one such as `4beam`).
    #[arg(long, default_value = "velodyne_points")]
    pub lidar_folder: String,
    /// Depth value per pixel.
    #[arg(long, value_enum, default_value_t = DepthKindArg::CameraZ)]
    pub depth: DepthKindArg,
    /// Pixel convention.
    #[arg(long, value_enum, default_value_t = PixelArg::Devkit)]
    pub pixel: PixelArg,
    /// Network resolution `WxH` (e.g. 640x192); native resolution when absent.
    #[arg(long)]
    pub net_size: Option<String>,
    /// Alignment of the network-resolution map.
    #[arg(long, value_enum, default_value_t = AlignmentArg::Pad)]
    pub alignment: AlignmentArg,
    /// Mirror the map left-right.
    #[arg(long)]
    pub flip: bool,
    /// Output formats (repeatable).
    #[arg(long, value_enum, default_values_t = [MapFormat::Png16, MapFormat::Color])]
    pub format: Vec<MapFormat>,
    /// Output folder (files named `<index:06>.<ext>` in split order).
    #[arg(long)]
    pub out: PathBuf,
}

/// PDR construction mode.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum PdrModeArg {
    /// The official 9-pixel stencil (confidence 1/(1+L1)).
    Stencil,
    /// The paper's disc of radius `--radius`.
    Disc,
}

/// `pdr` arguments.
#[derive(Debug, Args)]
pub struct PdrArgs {
    /// Frames to process.
    #[command(flatten)]
    pub split: SplitArgs,
    /// LiDAR folder inside each drive.
    #[arg(long, default_value = "4beam")]
    pub lidar_folder: String,
    /// PDR mode.
    #[arg(long, value_enum, default_value_t = PdrModeArg::Stencil)]
    pub mode: PdrModeArg,
    /// Disc radius in pixels (disc mode).
    #[arg(long, default_value_t = 2.0)]
    pub radius: f32,
    /// Network resolution `WxH`.
    #[arg(long, default_value = "640x192")]
    pub net_size: String,
    /// Alignment of the LiDAR map.
    #[arg(long, value_enum, default_value_t = AlignmentArg::Pad)]
    pub alignment: AlignmentArg,
    /// Build the PDR of the left-right mirrored map.
    #[arg(long)]
    pub flip: bool,
    /// Output folder: `<index:06>.npy` (2×H×W f32: depth/100, confidence) and a colour PNG.
    #[arg(long)]
    pub out: PathBuf,
}

/// `export-gt` arguments.
#[derive(Debug, Args)]
pub struct ExportGtArgs {
    /// Frames to process.
    #[command(flatten)]
    pub split: SplitArgs,
    /// Depth value: velodyne x is the official Eigen GT.
    #[arg(long, value_enum, default_value_t = DepthKindArg::VeloX)]
    pub depth: DepthKindArg,
    /// Pixel convention.
    #[arg(long, value_enum, default_value_t = PixelArg::Devkit)]
    pub pixel: PixelArg,
    /// Always project into camera 02 (official) instead of the split line's camera.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub left_camera_only: bool,
    /// File format of the maps.
    #[arg(long, value_enum, default_value_t = GtFormat::Npy)]
    pub format: GtFormat,
    /// Output folder: `<index:06>.npy|png` in split order, plus a copy of the split.
    #[arg(long)]
    pub out: PathBuf,
}

/// File format of exported GT maps.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum GtFormat {
    /// `.npy` float32: exact, like the official `gt_depths.npz`.
    Npy,
    /// KITTI depth PNG (uint16, metres × 256; quantised to 1/256 m).
    Png16,
}

impl GtFormat {
    /// File extension.
    pub fn ext(self) -> &'static str {
        match self {
            GtFormat::Npy => "npy",
            GtFormat::Png16 => "png",
        }
    }
}

/// Ground-truth scaling protocol.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum ScalingArg {
    /// Per-image median(GT)/median(pred) (the mono protocol of the paper's tables).
    Median,
    /// No scaling: the prediction is taken as metric.
    None,
    /// median(LiDAR)/median(pred) over the sparse LiDAR points only (metric protocol).
    Lidar,
}

/// Crop applied before metrics.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum CropArg {
    /// Garg crop (official default).
    Garg,
    /// Eigen crop.
    Eigen,
    /// Whole image.
    None,
}

/// What the prediction files hold.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum PredKind {
    /// Depth in metres (or network units with scaling).
    Depth,
    /// Disparity = 1/depth (resized to GT size as disparity, like the official script).
    Disparity,
}

/// `eval` arguments: either prediction files against GT files (`--pred`, `--gt`), or a trained
/// model over a split (`--model`, `--data`, `--split`).
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Folder of GT maps (`<index:06>.png` or `.npy`, from `export-gt`).
    #[arg(long, requires = "pred", conflicts_with = "model")]
    pub gt: Option<PathBuf>,
    /// Folder of predictions with the same names (`.png` KITTI depth or `.npy`); with
    /// `--completion-root`, PNG16 named like the benchmark's submission files.
    #[arg(long)]
    pub pred: Option<PathBuf>,
    /// A KITTI depth-completion root (holding `depth_selection/`): evaluate `--pred` (or
    /// `--model`'s in-memory predictions) on its `val_selection_cropped` GT with the completion
    /// metrics (use `--scaling none` for the benchmark's metric protocol).
    #[arg(long, conflicts_with_all = ["gt", "data", "split"])]
    pub completion_root: Option<PathBuf>,
    /// A checkpoint folder (ours, a training run's folder for its newest checkpoint, or an
    /// official `.pth` folder) to evaluate over `--split` (with `--data`), or over the val
    /// selection of `--completion-root`.
    #[arg(long, conflicts_with = "pred")]
    pub model: Option<PathBuf>,
    /// KITTI raw root (with `--model`).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Split file (with `--model`); the test split, e.g. `splits/eigen/test_files.txt`.
    #[arg(long)]
    pub split: Option<PathBuf>,
    /// GT of the model evaluation: the projected 64-beam velodyne (official) or the dense depth of
    /// a synthetic drive.
    #[arg(long, value_enum, default_value_t = GtSourceArg::Velodyne)]
    pub gt_source: GtSourceArg,
    /// `cpu`, `cuda` or `cuda:N` (with `--model`).
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// libtorch threads (0 = libtorch's default).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Also evaluate the model's depth after GDC with the frame's sparse LiDAR (with `--model`;
    /// with `--completion-root`, the GDC-corrected depth is what is evaluated).
    #[arg(long, requires = "model")]
    pub gdc: bool,
    /// Run that GDC on libtorch tensors on this device (`cpu`, `cuda`, `cuda:N`) instead of the
    /// Rust solver.
    #[arg(long, requires = "gdc")]
    pub gdc_device: Option<String>,
    /// What the predictions hold.
    #[arg(long, value_enum, default_value_t = PredKind::Depth)]
    pub pred_kind: PredKind,
    /// Scaling protocol.
    #[arg(long, value_enum, default_value_t = ScalingArg::Median)]
    pub scaling: ScalingArg,
    /// Folder of sparse LiDAR maps at GT size (`<index:06>.png`) for `--scaling lidar`.
    #[arg(long)]
    pub lidar: Option<PathBuf>,
    /// Multiply predictions by this factor first (e.g. 26 for stage-1 network units).
    #[arg(long, default_value_t = 1.0)]
    pub pred_scale: f32,
    /// Crop.
    #[arg(long, value_enum, default_value_t = CropArg::Garg)]
    pub crop: CropArg,
    /// Depth-completion metrics (RMSE/MAE mm, iRMSE/iMAE 1/km) instead of Eigen's.
    #[arg(long)]
    pub completion: bool,
    /// Write the metrics as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write colour-mapped depth and error images for the first N frames into this folder.
    #[arg(long)]
    pub images: Option<PathBuf>,
    /// How many frames get images.
    #[arg(long, default_value_t = 4)]
    pub num_images: usize,
}

/// Ground truth for a model evaluation.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum GtSourceArg {
    /// The full velodyne scan projected into the image (velodyne x, devkit pixels): official.
    Velodyne,
    /// The dense camera-z GT of a drive made by `fusiondepth synth` (`<drive>/gt/depth_02`).
    Synth,
}

/// Where the LiDAR enters the depth network.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum FusionArg {
    /// FusionDepth: separate PDR encoder, features summed at every level (default).
    Feature,
    /// Monocular baseline: the image only.
    #[value(alias = "image_only")]
    ImageOnly,
    /// RGB + sparse depth as a 4-channel input.
    #[value(alias = "input_sparse")]
    InputSparse,
    /// RGB + PDR as a 5-channel input.
    #[value(alias = "input_pdr")]
    InputPdr,
    /// PDR concatenated before the last disparity head.
    Output,
}

/// The LiDAR loss term.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum LidarLossArg {
    /// The official scale-invariant term with its ×26 (network depth × 26 = metres).
    Official,
    /// The same term without the ×26: the network predicts metres.
    Metric,
    /// No LiDAR term (pure self-supervision; scale from GT or LiDAR at evaluation).
    Off,
}

/// Flags shared by `train` and `refine`: they override the run configuration file.
#[derive(Debug, Args)]
pub struct RunFlags {
    /// Run configuration, TOML or JSON (by extension). Unknown keys are errors.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// KITTI raw root.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Training split file.
    #[arg(long)]
    pub split: Option<PathBuf>,
    /// Held-out validation split (never the test split).
    #[arg(long)]
    pub val_split: Option<PathBuf>,
    /// Output folder: checkpoints/, log.csv, val.jsonl, loss_curve.png.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Samples per step (the schedule follows it: epochs 136//bs, lr 1e-4·bs/8).
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Override the number of epochs.
    #[arg(long)]
    pub epochs: Option<u64>,
    /// Override the initial learning rate.
    #[arg(long)]
    pub lr: Option<f64>,
    /// Stop after this many optimiser steps in total.
    #[arg(long)]
    pub max_steps: Option<u64>,
    /// `cpu`, `cuda` or `cuda:N`.
    #[arg(long)]
    pub device: Option<String>,
    /// libtorch threads (0 = libtorch's default; 1 on a busy machine).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Checkpoint every N steps (0 = at epoch ends only).
    #[arg(long)]
    pub checkpoint_every: Option<u64>,
    /// Validate every N steps (0 = at epoch ends only).
    #[arg(long)]
    pub val_every: Option<u64>,
    /// Keep only the newest N checkpoints (0 = all; default 3).
    #[arg(long)]
    pub keep_checkpoints: Option<usize>,
    /// Data-loading worker threads (default: one per core).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Memory cap of the cache of resized frames and LiDAR maps, MiB (0 = off; default 2048).
    /// With room for the whole training set, every epoch after the first reads no file.
    #[arg(long)]
    pub cache_mib: Option<usize>,
    /// Validation GT.
    #[arg(long, value_enum)]
    pub val_gt: Option<GtSourceArg>,
    /// Continue from the newest checkpoint in `--out`.
    #[arg(long)]
    pub resume: bool,
    /// Print the effective configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
}

/// `train` arguments. A config file (`--config run.toml` or `.json`, the fields of fd-train's
/// `RunConfig`) sets everything; the flags override it.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Configuration file and the flags shared with `refine`.
    #[command(flatten)]
    pub run: RunFlags,
    /// Network input `WxH` (multiples of 32; official 640x192).
    #[arg(long)]
    pub size: Option<String>,
    /// Fusion mode.
    #[arg(long, value_enum)]
    pub fusion: Option<FusionArg>,
    /// LiDAR loss.
    #[arg(long, value_enum)]
    pub lidar_loss: Option<LidarLossArg>,
    /// Named beam set simulated from the 64-beam scans.
    #[arg(long, value_enum, conflicts_with_all = ["rows", "random"])]
    pub beams: Option<BeamPreset>,
    /// Explicit angular-grid rows (0..63), e.g. `2,7,12,16`.
    #[arg(long, value_delimiter = ',', conflicts_with = "random")]
    pub rows: Option<Vec<usize>>,
    /// About N random LiDAR points instead of beams.
    #[arg(long)]
    pub random: Option<usize>,
    /// The whole 64-beam scan as the LiDAR input (no sub-sampling; recorded in the checkpoint).
    #[arg(long, conflicts_with_all = ["beams", "rows", "random"])]
    pub full_scan: bool,
    /// torchvision ImageNet ResNet `.pth` to initialise the encoders from.
    #[arg(long)]
    pub imagenet: Option<PathBuf>,
    /// Seed of weights, data order and augmentation.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Depth-completion mode: train on this KITTI depth-completion root's `train` drives (RGB
    /// and calibration from `--data`, the KITTI raw root), the 1216x352 bottom crop, the full
    /// projected velodyne (`velodyne_raw`) as the LiDAR input; validate on its val selection.
    #[arg(long)]
    pub completion_root: Option<PathBuf>,
}

/// GDC parameter set.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum GdcPreset {
    /// FusionDepth's teacher for beam LiDAR: k 10, pitch band (−0.1°, 4°).
    Beams,
    /// Random-point LiDAR: band (−1.5°, 9°).
    Random,
    /// Depth completion (full 64-beam input): band (−3°, 9°).
    Completion,
}

/// CG implementation of GDC (the same results).
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum GdcSolverArg {
    /// The unrolled sweep (default).
    Fast,
    /// The plain loop the parity tests are named after.
    Reference,
}

impl From<GdcSolverArg> for fd_gdc::GdcSolver {
    fn from(s: GdcSolverArg) -> Self {
        match s {
            GdcSolverArg::Fast => Self::Fast,
            GdcSolverArg::Reference => Self::Reference,
        }
    }
}

impl From<DepthKindArg> for fd_geom::projection::DepthKind {
    fn from(d: DepthKindArg) -> Self {
        match d {
            DepthKindArg::CameraZ => Self::CameraZ,
            DepthKindArg::VeloX => Self::VeloX,
        }
    }
}

/// `gdc` arguments.
#[derive(Debug, Args)]
pub struct GdcArgs {
    /// Frames to correct.
    #[command(flatten)]
    pub split: SplitArgs,
    /// Folder of predictions `<index:06>.npy|png` in split order (any resolution: the LiDAR is
    /// projected with the camera scaled to it).
    #[arg(long, required_unless_present = "model", conflicts_with = "model")]
    pub pred: Option<PathBuf>,
    /// Instead of prediction files: run this stage-1 checkpoint on every frame and write the
    /// stage-2 teacher ("enhanced depth") cache, `<out>/<date>/<drive>/image_0X/%010d.npy`.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// `cpu`, `cuda` or `cuda:N` (with `--model`).
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// libtorch threads (with `--model`; 0 = libtorch's default).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// What the predictions hold.
    #[arg(long, value_enum, default_value_t = PredKind::Depth)]
    pub pred_kind: PredKind,
    /// Multiply depth (or divide disparity) by this to get metres (26 for stage-1 network units).
    #[arg(long, default_value_t = 1.0)]
    pub pred_scale: f32,
    /// LiDAR folder inside each drive: `velodyne_points` (raw) or a sparsified one (`4beam`).
    #[arg(long, default_value = "velodyne_points")]
    pub lidar_folder: String,
    /// Sample these beams from the scans on the fly (default: FusionDepth's 4 beams; pass
    /// `--no-sampling` to use the scans as they are).
    #[arg(long, value_enum, default_value_t = BeamPreset::Fusiondepth)]
    pub beam_set: BeamPreset,
    /// Use the LiDAR folder's scans as they are (e.g. already sparsified).
    #[arg(long)]
    pub no_sampling: bool,
    /// GDC parameters.
    #[arg(long, value_enum, default_value_t = GdcPreset::Beams)]
    pub params: GdcPreset,
    /// How CG runs: `fast` (default) or `reference` (the plain loop; the same bits, slower).
    #[arg(long, value_enum, default_value_t = GdcSolverArg::Fast)]
    pub solver: GdcSolverArg,
    /// Run GDC on libtorch tensors on this device (`cpu`, `cuda`, `cuda:N`) instead of the Rust
    /// solver: the same correction, for GPUs.
    #[arg(long)]
    pub gdc_device: Option<String>,
    /// Depth written into the LiDAR map given to GDC: camera z (geometrically right) or
    /// velodyne x, which the official teacher (`inf_gdc.py`) uses: ≈ 0.28 m deeper on KITTI.
    #[arg(long, value_enum, default_value_t = DepthKindArg::CameraZ)]
    pub lidar_depth: DepthKindArg,
    /// Output folder: `<index:06>.npy` (metres) per frame.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write KITTI depth PNGs (uint16, metres × 256).
    #[arg(long)]
    pub png: bool,
    /// Redo frames whose output exists (default: skip them, so an interrupted run resumes).
    #[arg(long)]
    pub overwrite: bool,
    /// Which part of the job this process does.
    #[command(flatten)]
    pub shard: ShardArgs,
}

/// Splitting a batch job over processes or machines.
#[derive(Debug, Clone, Args)]
pub struct ShardArgs {
    /// Do part K (from 0) of N: the frames whose position in the list is K modulo N, so N
    /// processes (a job array) cover the list exactly once, each resumable and with a lock of
    /// its own. Default: `RANK`/`WORLD_SIZE` when a launcher sets them, else the whole list.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<fd_kitti::Shard>,
}

impl ShardArgs {
    /// The part to do: `--shard`, else the launcher's `RANK`/`WORLD_SIZE`, else everything.
    pub fn resolve(&self) -> Result<fd_kitti::Shard, fd_kitti::KittiError> {
        match self.shard {
            Some(s) => Ok(s),
            None => fd_kitti::Shard::from_env(),
        }
    }
}

/// Camera of a KITTI frame.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum CameraArg {
    /// Camera 02 (left colour).
    L,
    /// Camera 03 (right colour).
    R,
}

/// Frame of the PLY points.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum PlyFrameArg {
    /// Velodyne: x forward, y left, z up.
    Velodyne,
    /// Rectified camera 0.
    Rect,
    /// The rectified frame of the image's own camera.
    Camera,
}

/// Model-side inference settings shared by `infer` and `export-detection`.
#[derive(Debug, Args, Clone)]
pub struct PredictArgs {
    /// A checkpoint folder (ours, a training run's folder for its newest checkpoint, or an
    /// official `.pth` folder); its metadata fixes the preprocessing (resolution, PDR, LiDAR
    /// input and alignment, metric scale).
    #[arg(long)]
    pub model: PathBuf,
    /// Sub-sample dense scans to the checkpoint's training beams (e.g. 64 → 4) before use.
    #[arg(long, conflicts_with = "rows")]
    pub sample: bool,
    /// Sub-sample to these angular-grid rows instead (e.g. `2,7,12,16`).
    #[arg(long, value_delimiter = ',')]
    pub rows: Option<Vec<usize>>,
    /// Correct the depth with the frame's LiDAR by GDC (slower, more accurate near the beams).
    #[arg(long)]
    pub gdc: bool,
    /// Run that GDC on libtorch tensors on this device (`cpu`, `cuda`, `cuda:N`) instead of the
    /// Rust solver: the same correction, for GPUs.
    #[arg(long, requires = "gdc")]
    pub gdc_device: Option<String>,
    /// Scale the network depth by median(LiDAR)/median(prediction) instead of the checkpoint's
    /// metres per unit (for cameras unlike the training camera).
    #[arg(long)]
    pub lidar_scale: bool,
    /// Use a stage-2 checkpoint's stage-1 depth, not its RefineNet output.
    #[arg(long)]
    pub no_refine: bool,
    /// Accept images whose size differs from the calibration's.
    #[arg(long)]
    pub no_size_check: bool,
    /// `cpu`, `cuda` or `cuda:N`.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// libtorch threads (0 = libtorch's default; 1 is fastest on a busy machine).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Drop cloud points deeper than this (m).
    #[arg(long)]
    pub max_depth: Option<f32>,
    /// Keep every n-th pixel in the clouds.
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
}

/// `infer` arguments: frames from a KITTI raw split, or one image + scan + calibration.
#[derive(Debug, Args)]
pub struct InferArgs {
    /// Model and inference settings.
    #[command(flatten)]
    pub predict: PredictArgs,
    /// KITTI raw root (with `--split`).
    #[arg(long, requires = "split", conflicts_with = "image")]
    pub data: Option<PathBuf>,
    /// Split file of the frames to run.
    #[arg(long, requires = "data")]
    pub split: Option<PathBuf>,
    /// One image (PNG or JPEG), with `--scan` and a calibration.
    #[arg(long, requires = "scan")]
    pub image: Option<PathBuf>,
    /// Its LiDAR scan (KITTI velodyne `.bin`, float32 x, y, z, r).
    #[arg(long, requires = "image")]
    pub scan: Option<PathBuf>,
    /// KITTI raw calibration folder (`calib_cam_to_cam.txt`, `calib_velo_to_cam.txt`).
    #[arg(long, conflicts_with_all = ["object_calib", "intrinsics"])]
    pub calib_dir: Option<PathBuf>,
    /// KITTI object calibration file (P2, R0_rect, Tr_velo_to_cam).
    #[arg(long, conflicts_with = "intrinsics")]
    pub object_calib: Option<PathBuf>,
    /// Pinhole intrinsics `fx,fy,cx,cy` in pixels (with `--extrinsic`).
    #[arg(long, value_delimiter = ',', requires = "extrinsic")]
    pub intrinsics: Option<Vec<f64>>,
    /// Text file with the 3×4 or 4×4 camera-from-velodyne transform (12 or 16 numbers).
    #[arg(long)]
    pub extrinsic: Option<PathBuf>,
    /// Camera of `--calib-dir` / `--object-calib`.
    #[arg(long, value_enum, default_value_t = CameraArg::L)]
    pub camera: CameraArg,
    /// Output folder (one subfolder per kind). With `--completion-root`: the submission PNG16s
    /// themselves (metres × 256, named as the benchmark expects); for `--set test` this folder's
    /// files are what one zips and uploads to the KITTI depth-completion server.
    #[arg(long)]
    pub out: PathBuf,
    /// A KITTI depth-completion root (holding `depth_selection/`): predict every frame of `--set`
    /// from its RGB, `velodyne_raw` sparse depth and intrinsics file, and write the benchmark's
    /// submission PNG16s into `--out` (a frame that fails is named and the rest go on).
    #[arg(
        long,
        requires = "set",
        conflicts_with_all = ["data", "split", "image", "scan", "png16", "npy", "color", "ply", "bin", "sample", "rows"]
    )]
    pub completion_root: Option<PathBuf>,
    /// The completion set to predict: `val_selection` (scored by `eval --completion-root --pred`)
    /// or `test` (for the benchmark server).
    #[arg(long, value_enum, requires = "completion_root")]
    pub set: Option<CompletionSetArg>,
    /// With `--completion-root`: also write magma colour maps of the predictions into this
    /// folder (kept out of `--out`, which must hold only the submission files).
    #[arg(long = "colour", value_name = "DIR", requires = "completion_root")]
    pub colour_dir: Option<PathBuf>,
    /// Write KITTI depth PNG16 (metres × 256) into `depth_png/`.
    #[arg(long)]
    pub png16: bool,
    /// Write `.npy` float32 depth into `depth_npy/`.
    #[arg(long)]
    pub npy: bool,
    /// Write magma colour maps into `depth_color/`.
    #[arg(long)]
    pub color: bool,
    /// Write PLY point clouds (image-coloured) into `cloud_ply/`.
    #[arg(long)]
    pub ply: bool,
    /// Frame of the PLY points.
    #[arg(long, value_enum, default_value_t = PlyFrameArg::Velodyne)]
    pub ply_frame: PlyFrameArg,
    /// Write velodyne-frame KITTI `.bin` clouds into `cloud_bin/`.
    #[arg(long)]
    pub bin: bool,
    /// Frames prepared ahead of the network.
    /// Skip frames whose selected outputs all exist already, so an interrupted (or sharded)
    /// job goes on where it stopped (default: every frame is predicted and written again).
    #[arg(long)]
    pub resume: bool,
    /// Which part of the frames this process does.
    #[command(flatten)]
    pub shard: ShardArgs,
    #[arg(long, default_value_t = 2)]
    pub prefetch: usize,
}

/// A cropped set of the KITTI depth-completion layout.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum CompletionSetArg {
    /// `depth_selection/val_selection_cropped` (1 000 frames with GT).
    #[value(name = "val_selection")]
    #[value(alias = "val_selection")]
    ValSelection,
    /// `depth_selection/test_depth_completion_anonymous` (1 000 frames, GT on the server).
    Test,
}

/// `export-detection` arguments.
#[derive(Debug, Args)]
pub struct ExportDetectionArgs {
    /// Model and inference settings.
    #[command(flatten)]
    pub predict: PredictArgs,
    /// KITTI object root (holding `training/` and `testing/`).
    #[arg(long)]
    pub kitti_object: PathBuf,
    /// Which half.
    #[arg(long, value_enum, default_value_t = ObjectSplitArg::Training)]
    pub object_split: ObjectSplitArg,
    /// Frame ids, e.g. `0-99` or `3,7,12` (default: every frame with an image).
    #[arg(long)]
    pub ids: Option<String>,
    /// Keep cloud points at most this high above the velodyne (Pseudo-LiDAR keeps < 1 m).
    #[arg(long, default_value_t = 1.0)]
    pub max_height: f32,
    /// Output root: `<out>/<split>/depth/%06d.png`, `<out>/<split>/pseudo-lidar_velodyne/%06d.bin`.
    #[arg(long)]
    pub out: PathBuf,
    /// Which part of the frames this process does.
    #[command(flatten)]
    pub shard: ShardArgs,
}

/// Half of the KITTI object dataset.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum ObjectSplitArg {
    /// `training/`.
    Training,
    /// `testing/`.
    Testing,
}

/// `refine` arguments. A config file (`--config stage2.toml` or `.json`, the fields of
/// fd-train's `RefineRunConfig`) sets everything; the flags override it.
#[derive(Debug, Args)]
pub struct RefineArgs {
    /// Configuration file and the flags shared with `train`.
    #[command(flatten)]
    pub run: RunFlags,
    /// The stage-1 checkpoint whose networks are frozen (its preprocessing is reused).
    #[arg(long)]
    pub stage1: Option<PathBuf>,
    /// The teacher cache written by `fusiondepth gdc --model <stage1>`.
    #[arg(long)]
    pub teacher: Option<PathBuf>,
    /// The reference's exact loss setup (fresh RefineNet, 2 m gate from step 0) instead of the
    /// default warm start.
    #[arg(long)]
    pub official_loss: bool,
}

/// `bench` arguments.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// A velodyne `.bin` to time on; a synthetic 64-beam scan when absent.
    #[arg(long)]
    pub scan: Option<PathBuf>,
    /// Calibration folder (with `calib_cam_to_cam.txt`, `calib_velo_to_cam.txt`) for `--scan`.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Repetitions.
    #[arg(long, default_value_t = 200)]
    pub iters: usize,
}

/// `demo` arguments.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Output folder.
    #[arg(long, default_value = "demo")]
    pub out: PathBuf,
    /// Frames in the synthetic drive.
    #[arg(long, default_value_t = 40)]
    pub frames: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Training steps of the demo model (0 = skip training: priors only).
    #[arg(long, default_value_t = 240)]
    pub train_steps: u64,
    /// Network input `WxH` of the demo model.
    #[arg(long, default_value = "192x64")]
    pub size: String,
    /// libtorch threads of the demo training (0 = libtorch's default).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

/// Parses `WxH` such as `640x192`.
pub fn parse_size(s: &str) -> anyhow::Result<fd_geom::ImageSize> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| anyhow::anyhow!("size `{s}` is not of the form WxH (e.g. 640x192)"))?;
    let w: usize = w
        .trim()
        .parse()
        .map_err(|_| anyhow::anyhow!("size `{s}`: bad width"))?;
    let h: usize = h
        .trim()
        .parse()
        .map_err(|_| anyhow::anyhow!("size `{s}`: bad height"))?;
    anyhow::ensure!(w > 0 && h > 0, "size `{s}` must be positive");
    Ok(fd_geom::ImageSize::new(w, h))
}
