//! The data settings: network size, augmentation, LiDAR simulation, PDR, workers and cache.

use serde::{Deserialize, Serialize};

use fd_geom::{BeamSelection, ImageSize, LidarAlignment, PdrMode, PdrWindow};

use crate::DataError;

/// monodepth2's KITTI average intrinsics `(fx/W, fy/H, cx/W, cy/H) = (0.58, 1.92, 0.5, 0.5)`,
/// what the official models trained with.
pub const KITTI_NORMALISED_K: [f64; 4] = [0.58, 1.92, 0.5, 0.5];

/// Default memory cap of the frame cache, MiB (about 5 000 frames at 640×192).
pub const DEFAULT_CACHE_MIB: usize = 2048;

/// Resampling filter of the RGB brought to the network size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ResizeFilter {
    /// Lanczos, support 3 (PIL `ANTIALIAS`, the reference).
    #[default]
    Lanczos3,
    /// Bilinear (triangle): several times faster, slightly softer.
    Triangle,
}

impl ResizeFilter {
    /// The `image` crate's filter.
    pub fn filter(self) -> image::imageops::FilterType {
        match self {
            ResizeFilter::Lanczos3 => image::imageops::FilterType::Lanczos3,
            ResizeFilter::Triangle => image::imageops::FilterType::Triangle,
        }
    }
}

/// What a network's sparse LiDAR input is made from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LidarInput {
    /// A velodyne scan sub-sampled with a beam selection (FusionDepth's 4-beam setting).
    #[default]
    #[serde(alias = "sampled-scan")]
    SampledScan,
    /// The whole scan as projected into the image (KITTI depth completion's `velodyne_raw`
    /// maps); the beam selection does not apply.
    #[serde(alias = "full-scan")]
    FullScan,
}

/// torchvision `ColorJitter` ranges.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JitterConfig {
    /// Probability that a sample is jittered at all (0.5).
    pub prob: f64,
    /// Brightness factor range (0.8, 1.2).
    pub brightness: [f64; 2],
    /// Contrast factor range.
    pub contrast: [f64; 2],
    /// Saturation factor range.
    pub saturation: [f64; 2],
    /// Hue shift range, in turns (±0.1).
    pub hue: [f64; 2],
}

impl Default for JitterConfig {
    fn default() -> Self {
        Self {
            prob: 0.5,
            brightness: [0.8, 1.2],
            contrast: [0.8, 1.2],
            saturation: [0.8, 1.2],
            hue: [-0.1, 0.1],
        }
    }
}

/// Data settings; `Default` is the official 640×192 run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// Network input `[height, width]` (multiples of 32).
    pub input_hw: [usize; 2],
    /// Probability of a horizontal flip per sample (0.5).
    pub flip_prob: f64,
    /// Colour jitter of the network inputs.
    pub jitter: JitterConfig,
    /// Pyramid filter.
    pub resize: ResizeFilter,
    /// Simulated LiDAR: which points of the raw scan are kept (official: 4 beams).
    pub beams: BeamSelection,
    /// `full_scan`: the whole scan is the LiDAR input and `beams` is ignored (64-beam input;
    /// completion runs always are).
    pub lidar_input: LidarInput,
    /// LiDAR-to-image placement (official: pad then max-pool).
    pub lidar_alignment: LidarAlignment,
    /// PDR neighbourhood.
    pub pdr_mode: PdrMode,
    /// PDR centre window; `None` = [`PdrWindow::official_for`] the input size.
    pub pdr_window: Option<PdrWindow>,
    /// Normalised intrinsics (fx/W, fy/H, cx/W, cy/H); KITTI's fixed values by default.
    pub intrinsics: [f64; 4],
    /// Worker threads building batches (0 = one per core).
    pub workers: usize,
    /// Batches prepared ahead of the trainer, per worker.
    pub prefetch: usize,
    /// Memory cap of the cache of resized frames and their LiDAR maps, MiB (0 = no cache).
    /// Each frame is the centre of one sample and a neighbour of two: a frame read once is
    /// served from memory while it stays in the cache.
    pub cache_mib: usize,
}

impl Default for DataConfig {
    fn default() -> Self {
        Self {
            input_hw: [192, 640],
            flip_prob: 0.5,
            jitter: JitterConfig::default(),
            resize: ResizeFilter::default(),
            beams: BeamSelection::default(),
            lidar_input: LidarInput::SampledScan,
            lidar_alignment: LidarAlignment::Pad,
            pdr_mode: PdrMode::Stencil,
            pdr_window: None,
            intrinsics: KITTI_NORMALISED_K,
            workers: 0,
            prefetch: 2,
            cache_mib: DEFAULT_CACHE_MIB,
        }
    }
}

impl DataConfig {
    /// The network input size.
    pub fn net_size(&self) -> ImageSize {
        ImageSize::new(self.input_hw[1], self.input_hw[0])
    }

    /// The worker count with 0 resolved to the machine's cores.
    pub fn worker_count(&self) -> usize {
        if self.workers > 0 {
            self.workers
        } else {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        }
    }

    /// Checks sizes and probabilities.
    pub fn validate(&self) -> Result<(), DataError> {
        let [h, w] = self.input_hw;
        if h == 0 || w == 0 || h % 32 != 0 || w % 32 != 0 {
            return Err(DataError::InvalidSetting {
                key: "data.input_hw",
                value: format!("{h}×{w}"),
                rule: "height and width must be positive multiples of 32",
            });
        }
        for (key, p) in [
            ("data.flip_prob", self.flip_prob),
            ("data.jitter.prob", self.jitter.prob),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(DataError::InvalidSetting {
                    key,
                    value: p.to_string(),
                    rule: "a probability must be in [0, 1]",
                });
            }
        }
        Ok(())
    }
}
