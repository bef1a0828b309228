//! Checks on every number of a run configuration before anything runs: a NaN learning rate or
//! a negative loss weight would otherwise train to the end and write NaN weights. Each failure
//! names the key as it is spelled in the TOML/JSON config.

use crate::data::{DataConfig, JitterConfig};
use crate::losses::{LidarLoss, LossConfig};
use crate::refine::{RefineLossConfig, RefineRunConfig};
use crate::trainer::{OptimConfig, RunConfig};
use crate::TrainError;

/// The error for `key` = `value`, which breaks `rule`.
fn invalid(key: &str, value: impl std::fmt::Display, rule: &str) -> TrainError {
    TrainError::InvalidSetting {
        key: key.to_owned(),
        value: value.to_string(),
        rule: rule.to_owned(),
    }
}

/// A finite number within `[lo, hi]`.
fn within(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), TrainError> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(invalid(
            key,
            v,
            &format!("must be a number in [{lo}, {hi}]"),
        ))
    }
}

/// A finite number > 0.
fn positive(key: &str, v: f64) -> Result<(), TrainError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(key, v, "must be a finite number > 0"))
    }
}

/// A finite number ≥ 0.
fn non_negative(key: &str, v: f64) -> Result<(), TrainError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(key, v, "must be a finite number >= 0"))
    }
}

/// A gate width: > 0, may be infinite (no gate).
fn gate(key: &str, v: f64) -> Result<(), TrainError> {
    if v > 0.0 {
        Ok(())
    } else {
        Err(invalid(key, v, "must be > 0 (inf for no gate)"))
    }
}

/// `[lo, hi]` with finite `lo_min <= lo < hi` (`hi` may not be infinite either).
fn range(key: &str, r: [f64; 2], lo_min: f64) -> Result<(), TrainError> {
    let [lo, hi] = r;
    if lo.is_finite() && hi.is_finite() && lo >= lo_min && lo < hi {
        Ok(())
    } else {
        Err(invalid(
            key,
            format!("[{lo}, {hi}]"),
            &format!("must be [min, max] with {lo_min} <= min < max, both finite"),
        ))
    }
}

/// `[lo, hi]` of finite numbers within `[floor, ceil]`, `lo <= hi` (a jitter range).
fn span(key: &str, r: [f64; 2], floor: f64, ceil: f64) -> Result<(), TrainError> {
    let [lo, hi] = r;
    if lo.is_finite() && hi.is_finite() && floor <= lo && lo <= hi && hi <= ceil {
        Ok(())
    } else {
        Err(invalid(
            key,
            format!("[{lo}, {hi}]"),
            &format!("must be [min, max] with {floor} <= min <= max <= {ceil}"),
        ))
    }
}

fn check_optim(o: &OptimConfig) -> Result<(), TrainError> {
    if o.batch_size == 0 {
        return Err(invalid("optim.batch_size", 0, "must be at least 1"));
    }
    if let Some(lr) = o.lr {
        positive("optim.lr", lr)?;
    }
    for (key, v) in [
        ("optim.epochs", o.epochs),
        ("optim.lr_step_epochs", o.lr_step_epochs),
        ("optim.max_steps", o.max_steps),
    ] {
        if v == Some(0) {
            return Err(invalid(
                key,
                0,
                "must be at least 1 (leave it out for the default)",
            ));
        }
    }
    Ok(())
}

fn check_jitter(j: &JitterConfig) -> Result<(), TrainError> {
    within("data.jitter.prob", j.prob, 0.0, 1.0)?;
    span("data.jitter.brightness", j.brightness, 0.0, f64::MAX)?;
    span("data.jitter.contrast", j.contrast, 0.0, f64::MAX)?;
    span("data.jitter.saturation", j.saturation, 0.0, f64::MAX)?;
    span("data.jitter.hue", j.hue, -0.5, 0.5)
}

fn check_data(d: &DataConfig) -> Result<(), TrainError> {
    d.validate()?;
    within("data.flip_prob", d.flip_prob, 0.0, 1.0)?;
    check_jitter(&d.jitter)?;
    for (i, v) in d.intrinsics.iter().enumerate() {
        positive(&format!("data.intrinsics[{i}]"), *v)?;
    }
    Ok(())
}

fn check_photometric(prefix: &str, l: &LossConfig) -> Result<(), TrainError> {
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

impl RunConfig {
    /// Checks every number of the run (finite, in range); the error names the config key.
    pub fn validate(&self) -> Result<(), TrainError> {
        check_optim(&self.optim)?;
        check_data(&self.data)?;
        check_photometric("loss.", &self.loss)?;
        check_lidar_loss(&self.loss)
    }
}

impl RefineRunConfig {
    /// Checks every number of the run (finite, in range); the error names the config key.
    pub fn validate(&self) -> Result<(), TrainError> {
        check_optim(&self.optim)?;
        check_data(&self.data)?;
        check_refine_loss(&self.loss)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        c.optim.lr = Some(f64::NAN);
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
        c.data.jitter.hue = [-0.1, 0.7];
        assert!(message(c.validate()).contains("data.jitter.hue"));

        let mut c = RunConfig::default();
        c.optim.max_steps = Some(0);
        assert!(message(c.validate()).contains("optim.max_steps"));

        let mut r = RefineRunConfig::default();
        r.loss.photometric.ssim_weight = 1.5;
        assert!(message(r.validate()).contains("loss.photometric.ssim_weight"));

        let mut r = RefineRunConfig::default();
        r.loss.init_depth_m = Some(0.0);
        assert!(message(r.validate()).contains("loss.init_depth_m"));
    }
}
