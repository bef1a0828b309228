//! The stage-1 training data: triplets (frames −1, 0, +1 of one camera) from KITTI raw and a
//! split file, resized to the training resolution with the frame-0 pyramid, colour-jittered
//! network inputs, a consistent horizontal flip, normalised intrinsics per scale, and the
//! N-beam LiDAR map and PDRs built on the fly from the raw velodyne scans (reference §2).
//!
//! The same samples can come from the KITTI depth-completion layout instead
//! ([`TrainDataset::completion`]): the frames of its `train` drives, RGB from KITTI raw, all three
//! frames cut to the benchmark's 1216×352 bottom crop (intrinsics moved with it), and the LiDAR
//! input is the full projected scan of `data_depth_velodyne` (no beam sampling), brought to the
//! network size with the same alignment rules.
//!
//! Every sample draws its augmentation from a ChaCha8 stream seeded by (seed, epoch, index), so
//! a batch is the same whatever thread built it.

use serde::{Deserialize, Serialize};

use fd_geom::{BeamSelection, ImageSize, LidarAlignment, PdrMode, PdrWindow};
use fd_nn::{Intrinsics, LidarInput};

use crate::TrainError;

pub mod augment;
pub mod batch;
pub mod dataset;
pub mod loader;

pub use augment::jitter;
pub use batch::{PerFrame, TrainBatch};
pub use dataset::{normalise_k, TrainDataset, TrainSample};
pub use fd_nn::ResizeFilter;
pub use loader::{collate, epoch_batches, Loader};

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
    /// Worker threads building samples (0 = rayon's default).
    pub workers: usize,
    /// Batches prepared ahead of the trainer.
    pub prefetch: usize,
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
            intrinsics: Intrinsics::KITTI.normalised,
            workers: 0,
            prefetch: 2,
        }
    }
}

impl DataConfig {
    fn net_size(&self) -> ImageSize {
        ImageSize::new(self.input_hw[1], self.input_hw[0])
    }

    /// Checks sizes and probabilities.
    pub fn validate(&self) -> Result<(), TrainError> {
        let [h, w] = self.input_hw;
        if h == 0 || w == 0 || h % 32 != 0 || w % 32 != 0 {
            return Err(TrainError::Config(format!(
                "input size {h}×{w} must be positive multiples of 32"
            )));
        }
        for (name, p) in [
            ("flip_prob", self.flip_prob),
            ("jitter.prob", self.jitter.prob),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(TrainError::Config(format!("{name} = {p} is not in [0, 1]")));
            }
        }
        Ok(())
    }
}
