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
    CameraZ,
    /// Velodyne x (the official evaluation GT convention).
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

/// `eval` arguments.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Folder of GT maps (`<index:06>.png` or `.npy`, from `export-gt`).
    #[arg(long)]
    pub gt: PathBuf,
    /// Folder of predictions with the same names (`.png` KITTI depth or `.npy`).
    #[arg(long)]
    pub pred: PathBuf,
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
    #[arg(long, default_value_t = 24)]
    pub frames: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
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
