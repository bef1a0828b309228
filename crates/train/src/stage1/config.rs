//! The stage-1 run configuration: networks, losses, view synthesis and the optional
//! depth-completion layout on top of the settings both stages share ([`RunCommon`]).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use fd_geom::ImageSize;
use fd_kitti::completion::KITTI_CROP;
use fd_nn::{Architecture, Backbone, Fusion};

use crate::run::RunCommon;
use crate::settings::{gate, non_negative, positive, range, within};
use crate::stage1::losses::{LidarLoss, LossConfig};
use crate::stage1::warp::GridConvention;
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

/// Depth-completion training: the KITTI depth-completion layout instead of split files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CompletionTraining {
    /// The completion root (`data_depth_velodyne/`, `data_depth_annotated/`, `depth_selection/`);
    /// RGB and calibration come from [`RunCommon::data_dir`] (KITTI raw).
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
    /// The settings both stages have (data, optimiser, intervals, seed, device, …); their keys
    /// sit at the top level of the file. `deny_unknown_fields` here rejects any key that neither
    /// this struct nor [`RunCommon`] takes.
    #[serde(flatten)]
    pub common: RunCommon,
    /// Where checkpoints and logs go.
    pub out_dir: PathBuf,
    /// Networks.
    pub model: ModelConfig,
    /// Losses.
    pub loss: LossConfig,
    /// View-synthesis sampling convention.
    pub grid: GridConvention,
    /// Depth-completion mode: train on the layout's `train` drives (the full projected scan as
    /// the LiDAR input, `train_split` optional and then a filter), validate on its val
    /// selection (`val_split` is not used).
    pub completion: Option<CompletionTraining>,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            common: RunCommon::default(),
            out_dir: PathBuf::from("runs/stage1"),
            model: ModelConfig::default(),
            loss: LossConfig::default(),
            grid: GridConvention::default(),
            completion: None,
        }
    }
}

impl RunConfig {
    /// Reads a JSON config (unknown keys are errors).
    pub fn from_json_file(path: &Path) -> Result<Self, TrainError> {
        crate::run::common::read_json(path)
    }

    /// Checks every number of the run (finite, in range); the error names the config key.
    pub fn validate(&self) -> Result<(), TrainError> {
        self.common.validate()?;
        check_photometric("loss.", &self.loss)?;
        check_lidar_loss(&self.loss)
    }
}

/// The photometric and smoothness weights of `l`, keys under `prefix` (stage 2 nests them).
pub(crate) fn check_photometric(prefix: &str, l: &LossConfig) -> Result<(), TrainError> {
    let key = |k: &str| format!("{prefix}{k}");
    within(&key("ssim_weight"), l.ssim_weight, 0.0, 1.0)?;
    non_negative(&key("smoothness_weight"), l.smoothness_weight)?;
    non_negative(&key("automask_noise"), l.automask_noise)
}

fn check_lidar_loss(l: &LossConfig) -> Result<(), TrainError> {
    if let LidarLoss::ScaleInvariant { metres_per_unit } = l.lidar {
        positive("loss.lidar.metres_per_unit", metres_per_unit)?;
    }
    non_negative("loss.lidar_weight", l.lidar_weight)?;
    gate("loss.lidar_gate_m", l.lidar_gate_m)?;
    within(
        "loss.lidar_variance_focus",
        l.lidar_variance_focus,
        0.0,
        1.0,
    )?;
    range("loss.lidar_range_m", l.lidar_range_m, 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_json_round_trips_and_rejects_unknown_keys() {
        let cfg = RunConfig::default();
        let j = serde_json::to_string(&cfg).unwrap();
        let back: RunConfig = serde_json::from_str(&j).unwrap();
        assert_eq!(back, cfg);
        assert!(serde_json::from_str::<RunConfig>(r#"{"batchsize": 3}"#).is_err());
        let partial: RunConfig = serde_json::from_str(r#"{"optim": {"batch_size": 8}}"#).unwrap();
        assert_eq!(partial.common.optim.schedule().epochs, 17);
    }

    #[test]
    fn the_flattened_common_keys_read_at_the_top_level_and_strays_are_refused() {
        let cfg: RunConfig = serde_json::from_str(
            r#"{"seed": 7, "out_dir": "o", "optim": {"batch_size": 2}, "model": {"pose_pdr": false}}"#,
        )
        .unwrap();
        assert_eq!((cfg.common.seed, cfg.common.optim.batch_size), (7, 2));
        assert_eq!(cfg.out_dir, PathBuf::from("o"));
        assert!(!cfg.model.pose_pdr);
        // A stage-2 key, a nested `common`, and an unknown key inside a common table.
        for bad in [
            r#"{"teacher_dir": "t"}"#,
            r#"{"common": {"seed": 1}}"#,
            r#"{"optim": {"batchsize": 2}}"#,
        ] {
            let e = serde_json::from_str::<RunConfig>(bad).expect_err(bad);
            assert!(e.to_string().contains("unknown field"), "{bad}: {e}");
        }
        let stored = serde_json::to_value(RunConfig::default()).unwrap();
        assert!(stored.get("common").is_none() && stored.get("seed").is_some());
    }
}
