//! KITTI depth-completion metrics per image, as FusionDepth `evaluate_completion.py`.
//!
//! Per image: clamp the prediction to `[min, max]`, mask `gt > 0.1` (f32; no upper bound and no
//! crop), optionally scale by median(gt) / median(pred), clamp again, then RMSE/MAE in mm and
//! iRMSE/iMAE in 1/km with inverse depths `1 / (d · 0.001)`, all in f32 like numpy.

use fd_geom::DepthMap;
use serde::{Deserialize, Serialize};

use crate::eigen::{apply_ratio, check_not_nan, check_same_size, clamp_depths, median_ratio};
use crate::sum::{numpy_mean_f32, numpy_mean_map};
use crate::{ImageEval, MetricSet, MetricsError};

/// The four leaderboard metrics of one image (or their mean over a split).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CompletionMetrics {
    /// √mean((1000g − 1000p)²), millimetres.
    pub rmse_mm: f64,
    /// mean|1000g − 1000p|, millimetres.
    pub mae_mm: f64,
    /// √mean((1/(0.001g) − 1/(0.001p))²), 1/km.
    pub irmse_per_km: f64,
    /// mean|1/(0.001g) − 1/(0.001p)|, 1/km.
    pub imae_per_km: f64,
}

impl MetricSet for CompletionMetrics {
    const NAMES: &'static [&'static str] = &["rmse_mm", "mae_mm", "irmse_per_km", "imae_per_km"];

    fn values(&self) -> Vec<f64> {
        vec![
            self.rmse_mm,
            self.mae_mm,
            self.irmse_per_km,
            self.imae_per_km,
        ]
    }

    fn from_values(v: &[f64]) -> Self {
        Self {
            rmse_mm: v[0],
            mae_mm: v[1],
            irmse_per_km: v[2],
            imae_per_km: v[3],
        }
    }
}

/// Settings of the completion evaluation (defaults as the official script).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CompletionConfig {
    /// Scale each image by median(gt) / median(pred) (the official default: on).
    pub median_scaling: bool,
    /// GT must be strictly above this (m); 0.1 officially.
    pub gt_min_depth: f32,
    /// Predictions are clamped up to this (m), before and after scaling.
    pub min_depth: f32,
    /// Predictions are clamped down to this (m), before and after scaling.
    pub max_depth: f32,
}

impl Default for CompletionConfig {
    fn default() -> Self {
        Self {
            median_scaling: true,
            gt_min_depth: 0.1,
            min_depth: 1e-3,
            max_depth: 80.0,
        }
    }
}

/// The official completion `compute_errors` on masked, scaled and clamped values.
pub fn compute_completion_errors(
    gt_m: &[f32],
    pred_m: &[f32],
) -> Result<CompletionMetrics, MetricsError> {
    if gt_m.len() != pred_m.len() {
        return Err(MetricsError::InvalidParameter(format!(
            "gt and pred value counts differ: {} vs {}",
            gt_m.len(),
            pred_m.len()
        )));
    }
    if gt_m.is_empty() {
        return Err(MetricsError::EmptyMask {
            what: "no (gt, pred) pairs to evaluate".into(),
        });
    }
    let pairs: Vec<(f32, f32)> = gt_m.iter().copied().zip(pred_m.iter().copied()).collect();
    let diff_mm: Vec<f32> = pairs
        .iter()
        .map(|&(g, p)| g * 1000.0 - p * 1000.0)
        .collect();
    let inv_diff_per_km: Vec<f32> = pairs
        .iter()
        .map(|&(g, p)| 1.0 / (g * 0.001) - 1.0 / (p * 0.001))
        .collect();
    let rmse = numpy_mean_map(&diff_mm, |d| d * d).sqrt();
    let mae = numpy_mean_map(&diff_mm, f32::abs);
    let irmse = numpy_mean_map(&inv_diff_per_km, |d| d * d).sqrt();
    let imae = numpy_mean_f32(&inv_diff_per_km.iter().map(|d| d.abs()).collect::<Vec<_>>());
    Ok(CompletionMetrics {
        rmse_mm: f64::from(rmse),
        mae_mm: f64::from(mae),
        irmse_per_km: f64::from(irmse),
        imae_per_km: f64::from(imae),
    })
}

/// Completion metrics of one image from a metric-depth prediction at the GT's size (352×1216 for
/// the val selection; resize beforehand if needed).
///
/// Returns the metrics, the number of GT pixels used and the ratio applied (1 when median
/// scaling is off). An image without valid GT is an error, never NaN.
pub fn completion_metrics(
    pred_depth_m: &DepthMap,
    gt_depth_m: &DepthMap,
    config: &CompletionConfig,
) -> Result<ImageEval<CompletionMetrics>, MetricsError> {
    let (min, max) = (config.min_depth, config.max_depth);
    if !(min.is_finite() && max.is_finite() && min > 0.0 && min < max) {
        return Err(MetricsError::InvalidParameter(format!(
            "clamp range must satisfy 0 < min_depth < max_depth, got ({min}, {max})"
        )));
    }
    check_same_size("prediction", gt_depth_m, pred_depth_m)?;
    let width = gt_depth_m.width();
    let gt_all = gt_depth_m.as_slice();
    let indices: Vec<usize> = (0..gt_all.len())
        .filter(|&i| gt_all[i] > config.gt_min_depth)
        .collect();
    if indices.is_empty() {
        return Err(MetricsError::EmptyMask {
            what: format!(
                "no ground-truth depth above {} m in a {} map",
                config.gt_min_depth,
                gt_depth_m.size()
            ),
        });
    }
    let gt: Vec<f32> = indices.iter().map(|&i| gt_all[i]).collect();
    let pred_all = pred_depth_m.as_slice();
    let mut pred: Vec<f32> = indices.iter().map(|&i| pred_all[i]).collect();
    check_not_nan(&pred, &indices, width)?;
    // The prediction stage clamps before the evaluation loop, which clamps again after scaling.
    clamp_depths(&mut pred, min, max);
    let ratio = if config.median_scaling {
        median_ratio(&gt, &pred, "ground truth")?
    } else {
        1.0
    };
    apply_ratio(&mut pred, ratio)?;
    clamp_depths(&mut pred, min, max);
    let metrics = compute_completion_errors(&gt, &pred)?;
    Ok(ImageEval {
        metrics,
        n: indices.len(),
        ratio,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use fd_geom::ImageSize;

    fn gt_map() -> DepthMap {
        let size = ImageSize::new(50, 20);
        let data = (0..size.area())
            .map(|i| {
                if i % 3 == 0 {
                    0.0
                } else {
                    1.0 + (i % 53) as f32 * 0.5
                }
            })
            .collect();
        DepthMap::from_vec(size, data).unwrap()
    }

    #[test]
    fn perfect_and_scaled_predictions() {
        let gt = gt_map();
        let r = completion_metrics(&gt, &gt, &CompletionConfig::default()).unwrap();
        assert_eq!(r.metrics.rmse_mm, 0.0);
        assert_eq!(r.metrics.imae_per_km, 0.0);
        assert_eq!(r.n, gt.count_valid());
        let doubled = gt.scaled(2.0);
        let on = completion_metrics(&doubled, &gt, &CompletionConfig::default()).unwrap();
        assert_eq!(on.ratio, 0.5);
        assert_eq!(on.metrics.mae_mm, 0.0);
        let off_cfg = CompletionConfig {
            median_scaling: false,
            ..Default::default()
        };
        let off = completion_metrics(&doubled, &gt, &off_cfg).unwrap();
        // |g − 2g| = g, so MAE is the mean GT depth in mm (clamping does not bite below 80 m).
        let gt_valid: Vec<f64> = gt
            .as_slice()
            .iter()
            .filter(|&&g| g > 0.1)
            .map(|&g| g as f64)
            .collect();
        let mean_gt_mm = 1000.0 * gt_valid.iter().sum::<f64>() / gt_valid.len() as f64;
        assert!((off.metrics.mae_mm - mean_gt_mm).abs() < 1e-3 * mean_gt_mm);
    }

    #[test]
    fn empty_gt_is_an_error() {
        let size = ImageSize::new(4, 4);
        let gt = DepthMap::from_vec(size, vec![0.1; 16]).unwrap();
        let err = completion_metrics(&gt, &gt, &CompletionConfig::default()).unwrap_err();
        assert!(matches!(err, MetricsError::EmptyMask { .. }), "{err}");
    }
}
