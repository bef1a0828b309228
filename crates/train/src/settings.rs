//! The rules that check every number of a run configuration before anything runs: a NaN
//! learning rate or a negative loss weight would otherwise train to the end and write NaN
//! weights. Each failure names the key as it is spelled in the TOML/JSON config. The checks of
//! the data settings live here; each config checks its own part with these rules
//! ([`crate::run::RunCommon::validate`], `RunConfig::validate`, `RefineRunConfig::validate`).

use crate::data::{DataConfig, JitterConfig};
use crate::TrainError;

/// The error for `key` = `value`, which breaks `rule`.
pub(crate) fn invalid(key: &str, value: impl std::fmt::Display, rule: &str) -> TrainError {
    TrainError::InvalidSetting {
        key: key.to_owned(),
        value: value.to_string(),
        rule: rule.to_owned(),
    }
}

/// A finite number within `[lo, hi]`.
pub(crate) fn within(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), TrainError> {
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
pub(crate) fn positive(key: &str, v: f64) -> Result<(), TrainError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(key, v, "must be a finite number > 0"))
    }
}

/// A finite number ≥ 0.
pub(crate) fn non_negative(key: &str, v: f64) -> Result<(), TrainError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(key, v, "must be a finite number >= 0"))
    }
}

/// A gate width: > 0, may be infinite (no gate).
pub(crate) fn gate(key: &str, v: f64) -> Result<(), TrainError> {
    if v > 0.0 {
        Ok(())
    } else {
        Err(invalid(key, v, "must be > 0 (inf for no gate)"))
    }
}

/// `[lo, hi]` with finite `lo_min <= lo < hi` (`hi` may not be infinite either).
pub(crate) fn range(key: &str, r: [f64; 2], lo_min: f64) -> Result<(), TrainError> {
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
pub(crate) fn span(key: &str, r: [f64; 2], floor: f64, ceil: f64) -> Result<(), TrainError> {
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

fn check_jitter(j: &JitterConfig) -> Result<(), TrainError> {
    within("data.jitter.prob", j.prob, 0.0, 1.0)?;
    span("data.jitter.brightness", j.brightness, 0.0, f64::MAX)?;
    span("data.jitter.contrast", j.contrast, 0.0, f64::MAX)?;
    span("data.jitter.saturation", j.saturation, 0.0, f64::MAX)?;
    span("data.jitter.hue", j.hue, -0.5, 0.5)
}

pub(crate) fn check_data(d: &DataConfig) -> Result<(), TrainError> {
    d.validate()?;
    within("data.flip_prob", d.flip_prob, 0.0, 1.0)?;
    check_jitter(&d.jitter)?;
    for (i, v) in d.intrinsics.iter().enumerate() {
        positive(&format!("data.intrinsics[{i}]"), *v)?;
    }
    Ok(())
}
