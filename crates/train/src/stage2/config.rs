//! The stage-2 run configuration: the frozen stage-1 checkpoint, the teacher cache and the
//! distillation losses on top of the settings both stages share ([`RunCommon`]).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::run::RunCommon;
use crate::settings::{gate, non_negative, positive, range, within};
use crate::stage1::config::check_photometric;
use crate::stage1::{GridConvention, LidarLoss, LossConfig};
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
    pub(crate) fn distill_config(&self, gated: bool) -> LossConfig {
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
    /// The settings both stages have (data, optimiser, intervals, seed, device, …); their keys
    /// sit at the top level of the file. `deny_unknown_fields` here rejects any key that neither
    /// this struct nor [`RunCommon`] takes.
    #[serde(flatten)]
    pub common: RunCommon,
    /// Stage-1 checkpoint (ours or an official folder); its networks are frozen.
    pub stage1_checkpoint: PathBuf,
    /// Teacher cache written by [`crate::stage2::teacher::generate_teacher`].
    pub teacher_dir: PathBuf,
    /// Where checkpoints and logs go.
    pub out_dir: PathBuf,
    /// Losses.
    pub loss: RefineLossConfig,
    /// View-synthesis sampling convention.
    pub grid: GridConvention,
    /// Fail when a training frame has no cached teacher (otherwise it is left out, with a warning).
    pub require_all_teachers: bool,
}

impl Default for RefineRunConfig {
    fn default() -> Self {
        Self {
            common: RunCommon::default(),
            stage1_checkpoint: PathBuf::new(),
            teacher_dir: PathBuf::new(),
            out_dir: PathBuf::from("runs/stage2"),
            loss: RefineLossConfig::default(),
            grid: GridConvention::default(),
            require_all_teachers: true,
        }
    }
}

impl RefineRunConfig {
    /// Reads a JSON config (unknown keys are errors).
    pub fn from_json_file(path: &Path) -> Result<Self, TrainError> {
        crate::run::common::read_json(path)
    }

    /// Checks every number of the run (finite, in range); the error names the config key.
    pub fn validate(&self) -> Result<(), TrainError> {
        self.common.validate()?;
        check_refine_loss(&self.loss)
    }
}

fn check_refine_loss(l: &RefineLossConfig) -> Result<(), TrainError> {
    check_photometric("loss.photometric.", &l.photometric)?;
    non_negative("loss.distill_weight", l.distill_weight)?;
    gate("loss.distill_gate_m", l.distill_gate_m)?;
    within(
        "loss.distill_variance_focus",
        l.distill_variance_focus,
        0.0,
        1.0,
    )?;
    range("loss.distill_range_m", l.distill_range_m, 0.0)?;
    if let Some(d) = l.init_depth_m {
        positive("loss.init_depth_m", d)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stage1::RunConfig;

    fn message(r: Result<(), TrainError>) -> String {
        r.expect_err("should be refused").to_string()
    }

    #[test]
    fn the_defaults_pass() {
        RunConfig::default().validate().unwrap();
        RefineRunConfig::default().validate().unwrap();
        let official = RefineRunConfig {
            loss: RefineLossConfig::official(),
            ..RefineRunConfig::default()
        };
        official.validate().unwrap();
    }

    #[test]
    fn each_bad_number_is_refused_naming_its_key() {
        let mut c = RunConfig::default();
        c.common.optim.lr = Some(f64::NAN);
        let m = message(c.validate());
        assert!(m.contains("optim.lr") && m.contains("NaN"), "{m}");

        let mut c = RunConfig::default();
        c.loss.lidar_weight = -0.1;
        assert!(message(c.validate()).contains("loss.lidar_weight"));

        let mut c = RunConfig::default();
        c.loss.lidar_range_m = [80.0, 1.0];
        assert!(message(c.validate()).contains("loss.lidar_range_m"));

        let mut c = RunConfig::default();
        c.loss.lidar = LidarLoss::ScaleInvariant {
            metres_per_unit: f64::INFINITY,
        };
        assert!(message(c.validate()).contains("loss.lidar.metres_per_unit"));

        let mut c = RunConfig::default();
        c.common.data.jitter.hue = [-0.1, 0.7];
        assert!(message(c.validate()).contains("data.jitter.hue"));

        let mut c = RunConfig::default();
        c.common.optim.max_steps = Some(0);
        assert!(message(c.validate()).contains("optim.max_steps"));

        let mut r = RefineRunConfig::default();
        r.loss.photometric.ssim_weight = 1.5;
        assert!(message(r.validate()).contains("loss.photometric.ssim_weight"));

        let mut r = RefineRunConfig::default();
        r.loss.init_depth_m = Some(0.0);
        assert!(message(r.validate()).contains("loss.init_depth_m"));
    }

    #[test]
    fn config_json_round_trips_and_rejects_unknown_keys() {
        let cfg = RefineRunConfig::default();
        let j = serde_json::to_string(&cfg).unwrap();
        assert_eq!(serde_json::from_str::<RefineRunConfig>(&j).unwrap(), cfg);
        assert!(serde_json::from_str::<RefineRunConfig>(r#"{"teacher": "x"}"#).is_err());
    }

    #[test]
    fn stage2_keeps_its_own_output_default_and_refuses_stage1_keys() {
        let cfg: RefineRunConfig = serde_json::from_str(r#"{"seed": 3}"#).unwrap();
        assert_eq!(cfg.out_dir, PathBuf::from("runs/stage2"));
        assert_eq!(cfg.common.seed, 3);
        for bad in [r#"{"model": {}}"#, r#"{"completion": null}"#] {
            let e = serde_json::from_str::<RefineRunConfig>(bad).expect_err(bad);
            assert!(e.to_string().contains("unknown field"), "{bad}: {e}");
        }
    }
}
