//! KITTI Eigen-split depth metrics, per image, as monodepth2/FusionDepth `evaluate_depth.py`.
//!
//! Per image: mask `min < gt < max` (f32 comparisons) inside the crop, scale the prediction
//! (per-image median ratio, a fixed factor, or a ratio from the sparse LiDAR), clamp it to
//! `[min, max]`, then the seven error measures with numpy's f32 arithmetic. The split result is
//! the plain mean over images ([`crate::MetricsAccumulator`]).

use fd_geom::{DepthMap, ImageSize};
use serde::{Deserialize, Serialize};

use crate::crop::CropRule;
use crate::median::Median;
use crate::resize::resize_bilinear_cv2;
use crate::sum::{numpy_mean_f32, numpy_mean_map};
use crate::{ImageEval, MetricSet, MetricsError};

/// The seven Eigen metrics of one image (or their mean over a split), in the official print order.
///
/// The first four are computed in f32 like numpy and widened; the δ's are exact `count / n`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EigenMetrics {
    /// mean(|g − p| / g).
    pub abs_rel: f64,
    /// mean((g − p)² / g) (divided by g, not g²).
    pub sq_rel: f64,
    /// √mean((g − p)²), metres.
    pub rmse: f64,
    /// √mean((ln g − ln p)²).
    pub rmse_log: f64,
    /// Fraction with max(g/p, p/g) < 1.25.
    pub a1: f64,
    /// Fraction with max(g/p, p/g) < 1.25².
    pub a2: f64,
    /// Fraction with max(g/p, p/g) < 1.25³.
    pub a3: f64,
}

impl MetricSet for EigenMetrics {
    const NAMES: &'static [&'static str] =
        &["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"];

    fn values(&self) -> Vec<f64> {
        vec![
            self.abs_rel,
            self.sq_rel,
            self.rmse,
            self.rmse_log,
            self.a1,
            self.a2,
            self.a3,
        ]
    }

    fn from_values(v: &[f64]) -> Self {
        Self {
            abs_rel: v[0],
            sq_rel: v[1],
            rmse: v[2],
            rmse_log: v[3],
            a1: v[4],
            a2: v[5],
            a3: v[6],
        }
    }
}

/// How the prediction is brought to metric scale before the metrics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scaling {
    /// Per-image ratio median(gt) / median(pred) over the evaluated pixels (numpy median), the
    /// official default for monocular models.
    #[default]
    MedianGt,
    /// No scaling (`--disable_median_scaling`, factor 1).
    None,
    /// A fixed factor and no median scaling (e.g. 26 for stage-1 outputs, 5.4 for stereo).
    Fixed(f32),
    /// Ratio median(lidar) / median(pred) over the sparse LiDAR pixels inside the crop with
    /// `min < lidar < max`: metric scale from the 4-beam input only, no GT involved.
    MedianLidar,
}

/// Settings of the Eigen evaluation (defaults: Garg crop, depths in (1e‑3, 80), median scaling).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EigenConfig {
    /// Crop applied to the validity mask.
    pub crop: CropRule,
    /// GT must be strictly above this (m); predictions are clamped up to it.
    pub min_depth: f32,
    /// GT must be strictly below this (m); predictions are clamped down to it.
    pub max_depth: f32,
    /// Scale alignment before clamping.
    pub scaling: Scaling,
}

impl Default for EigenConfig {
    fn default() -> Self {
        Self {
            crop: CropRule::Garg,
            min_depth: 1e-3,
            max_depth: 80.0,
            scaling: Scaling::MedianGt,
        }
    }
}

impl EigenConfig {
    fn validate(&self) -> Result<(), MetricsError> {
        let ok = self.min_depth.is_finite()
            && self.max_depth.is_finite()
            && self.min_depth >= 0.0
            && self.min_depth < self.max_depth;
        if !ok {
            return Err(MetricsError::InvalidParameter(format!(
                "depth range must satisfy 0 <= min_depth < max_depth, got ({}, {})",
                self.min_depth, self.max_depth
            )));
        }
        if let Scaling::Fixed(f) = self.scaling {
            if !(f.is_finite() && f > 0.0) {
                return Err(MetricsError::InvalidParameter(format!(
                    "fixed scale factor must be finite and positive, got {f}"
                )));
            }
        }
        Ok(())
    }
}

/// The official `compute_errors` on already masked, scaled and clamped values (same order).
pub fn compute_eigen_errors(gt_m: &[f32], pred_m: &[f32]) -> Result<EigenMetrics, MetricsError> {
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
    let n = pairs.len() as f64;
    let (mut c1, mut c2, mut c3) = (0usize, 0usize, 0usize);
    for &(g, p) in &pairs {
        let thresh = (g / p).max(p / g);
        c1 += usize::from(thresh < 1.25);
        c2 += usize::from(thresh < 1.25 * 1.25);
        c3 += usize::from(thresh < 1.25 * 1.25 * 1.25);
    }
    let sq_err: Vec<f32> = pairs.iter().map(|&(g, p)| (g - p) * (g - p)).collect();
    let rmse = numpy_mean_f32(&sq_err).sqrt();
    let rmse_log = numpy_mean_map(&pairs, |(g, p)| {
        let d = g.ln() - p.ln();
        d * d
    })
    .sqrt();
    let abs_rel = numpy_mean_map(&pairs, |(g, p)| (g - p).abs() / g);
    let sq_rel = numpy_mean_map(&pairs, |(g, p)| ((g - p) * (g - p)) / g);
    Ok(EigenMetrics {
        abs_rel: f64::from(abs_rel),
        sq_rel: f64::from(sq_rel),
        rmse: f64::from(rmse),
        rmse_log: f64::from(rmse_log),
        a1: c1 as f64 / n,
        a2: c2 as f64 / n,
        a3: c3 as f64 / n,
    })
}

/// Checks that `map` has the GT's size.
pub(crate) fn check_same_size(
    what: &str,
    gt: &DepthMap,
    map: &DepthMap,
) -> Result<(), MetricsError> {
    if gt.size() != map.size() {
        return Err(MetricsError::SizeMismatch {
            what: format!("{what} vs ground truth"),
            expected: gt.size(),
            found: map.size(),
        });
    }
    Ok(())
}

/// Rejects NaN predictions among the evaluated pixels (`indices` are their flat positions).
pub(crate) fn check_not_nan(
    pred: &[f32],
    indices: &[usize],
    width: usize,
) -> Result<(), MetricsError> {
    let mut nans = pred.iter().zip(indices).filter(|(p, _)| p.is_nan());
    match nans.next() {
        Some((_, &idx)) => Err(MetricsError::NanPrediction {
            count: 1 + nans.count(),
            row: idx / width,
            col: idx % width,
        }),
        None => Ok(()),
    }
}

/// Clamps like the official `p[p < min] = min; p[p > max] = max`.
pub(crate) fn clamp_depths(pred: &mut [f32], min: f32, max: f32) {
    for p in pred {
        if *p < min {
            *p = min;
        }
        if *p > max {
            *p = max;
        }
    }
}

/// Multiplies by `ratio` after checking it is usable (a zero median makes it infinite).
pub(crate) fn apply_ratio(pred: &mut [f32], ratio: f32) -> Result<(), MetricsError> {
    if !(ratio.is_finite() && ratio > 0.0) {
        return Err(MetricsError::BadScaleRatio { ratio });
    }
    if ratio != 1.0 {
        for p in pred {
            *p *= ratio;
        }
    }
    Ok(())
}

/// Eigen metrics of one image from a metric-depth prediction at the GT's size.
///
/// `lidar_m` is only read for [`Scaling::MedianLidar`] (sparse map, 0 = no return, GT size).
/// Returns the metrics, the number of evaluated pixels and the scale ratio applied (1 for
/// [`Scaling::None`]). An image with no valid GT pixel is an error, never NaN metrics.
pub fn eigen_metrics(
    pred_depth_m: &DepthMap,
    gt_depth_m: &DepthMap,
    lidar_m: Option<&DepthMap>,
    config: &EigenConfig,
) -> Result<ImageEval<EigenMetrics>, MetricsError> {
    config.validate()?;
    check_same_size("prediction", gt_depth_m, pred_depth_m)?;
    let (min, max) = (config.min_depth, config.max_depth);
    let size = gt_depth_m.size();
    let crop = config.crop.crop_for(size);
    let width = size.width;

    let gt_all = gt_depth_m.as_slice();
    let pred_all = pred_depth_m.as_slice();
    let mut indices = Vec::new();
    for row in crop.top..crop.bottom {
        for col in crop.left..crop.right {
            let idx = row * width + col;
            let g = gt_all[idx];
            if g > min && g < max {
                indices.push(idx);
            }
        }
    }
    if indices.is_empty() {
        return Err(MetricsError::EmptyMask {
            what: format!(
                "no ground-truth depth in ({min}, {max}) m inside crop {:?} of a {size} map",
                crop.as_array()
            ),
        });
    }
    let gt: Vec<f32> = indices.iter().map(|&i| gt_all[i]).collect();
    let mut pred: Vec<f32> = indices.iter().map(|&i| pred_all[i]).collect();
    check_not_nan(&pred, &indices, width)?;

    let ratio = match config.scaling {
        Scaling::None => 1.0,
        Scaling::Fixed(factor) => factor,
        Scaling::MedianGt => median_ratio(&gt, &pred, "ground truth")?,
        Scaling::MedianLidar => {
            let lidar = lidar_m.ok_or(MetricsError::MissingLidar)?;
            check_same_size("LiDAR map", gt_depth_m, lidar)?;
            lidar_median_ratio(pred_depth_m, lidar, &crop, (min, max))?
        }
    };
    apply_ratio(&mut pred, ratio)?;
    clamp_depths(&mut pred, min, max);
    let metrics = compute_eigen_errors(&gt, &pred)?;
    Ok(ImageEval {
        metrics,
        n: indices.len(),
        ratio,
    })
}

/// The one LiDAR-median scale of a prediction, used by `--scaling lidar`, the stage-2 teacher
/// (as `inf_gdc.py` does before GDC) and `infer --lidar-scale`: median(LiDAR) / median(prediction)
/// (numpy medians, f32) over the LiDAR pixels inside `crop` with `range_m.0 < LiDAR <
/// range_m.1`. The teacher and `infer` pass the Garg crop and (1e‑3, 80) m.
pub fn lidar_median_ratio(
    pred_m: &DepthMap,
    lidar_m: &DepthMap,
    crop: &crate::Crop,
    (min_m, max_m): (f32, f32),
) -> Result<f32, MetricsError> {
    if pred_m.size() != lidar_m.size() {
        return Err(MetricsError::SizeMismatch {
            what: "prediction vs LiDAR map".into(),
            expected: lidar_m.size(),
            found: pred_m.size(),
        });
    }
    let width = lidar_m.width();
    let (lidar_all, pred_all) = (lidar_m.as_slice(), pred_m.as_slice());
    let (mut lidar_vals, mut pred_vals) = (Vec::new(), Vec::new());
    for row in crop.top..crop.bottom {
        for col in crop.left..crop.right {
            let idx = row * width + col;
            let l = lidar_all[idx];
            if l > min_m && l < max_m {
                lidar_vals.push(l);
                pred_vals.push(pred_all[idx]);
            }
        }
    }
    median_ratio(&lidar_vals, &pred_vals, "LiDAR")
}

/// median(reference) / median(pred) with numpy's median, in f32.
pub(crate) fn median_ratio(
    reference: &[f32],
    pred: &[f32],
    what: &str,
) -> Result<f32, MetricsError> {
    let empty = || MetricsError::EmptyMask {
        what: format!("no {what} pixels for the median scaling ratio"),
    };
    let median_ref = Median::NumpyMean.of(reference).ok_or_else(empty)?;
    let median_pred = Median::NumpyMean.of(pred).ok_or_else(empty)?;
    Ok(median_ref / median_pred)
}

/// Metric depth at `size` from a scaled disparity of any size (the network's): cv2-bilinear
/// resize of the disparity (the official evaluation path; none at equal size), then
/// depth = (1 / disparity) × `metres_per_unit` in f32; a disparity ≤ 0 (no prediction) gives 0.
/// The one disparity → metres rule of the project (evaluation, teacher, inference).
pub fn depth_from_disparity(
    disp: &DepthMap,
    size: ImageSize,
    metres_per_unit: f32,
) -> Result<DepthMap, MetricsError> {
    let mut depth = resize_bilinear_cv2(disp, size)?;
    for v in depth.as_mut_slice() {
        *v = if *v > 0.0 {
            (1.0 / *v) * metres_per_unit
        } else {
            0.0
        };
    }
    Ok(depth)
}

/// The official path from a network's scaled disparity (any size, e.g. 192×640): cv2-bilinear
/// resize to the GT size, invert, then [`eigen_metrics`].
pub fn eigen_metrics_from_disparity(
    pred_disp: &DepthMap,
    gt_depth_m: &DepthMap,
    lidar_m: Option<&DepthMap>,
    config: &EigenConfig,
) -> Result<ImageEval<EigenMetrics>, MetricsError> {
    let depth = depth_from_disparity(pred_disp, gt_depth_m.size(), 1.0)?;
    eigen_metrics(&depth, gt_depth_m, lidar_m, config)
}

#[cfg(test)]
mod tests {
    use super::*;
    use fd_geom::ImageSize;

    fn gt_ramp(size: ImageSize) -> DepthMap {
        let data = (0..size.area())
            .map(|i| 2.0 + (i % 97) as f32 * 0.35)
            .collect();
        DepthMap::from_vec(size, data).unwrap()
    }

    #[test]
    fn perfect_prediction_is_perfect() {
        let gt = gt_ramp(ImageSize::new(64, 40));
        for scaling in [Scaling::None, Scaling::MedianGt] {
            let cfg = EigenConfig {
                scaling,
                ..Default::default()
            };
            let r = eigen_metrics(&gt, &gt, None, &cfg).unwrap();
            assert_eq!(r.metrics.abs_rel, 0.0);
            assert_eq!(r.metrics.rmse, 0.0);
            assert_eq!((r.metrics.a1, r.metrics.a2, r.metrics.a3), (1.0, 1.0, 1.0));
            assert_eq!(r.ratio, 1.0);
        }
    }

    #[test]
    fn doubled_prediction_needs_median_scaling() {
        let gt = gt_ramp(ImageSize::new(64, 40));
        let pred = gt.scaled(2.0);
        let on = eigen_metrics(&pred, &gt, None, &EigenConfig::default()).unwrap();
        assert_eq!(on.ratio, 0.5);
        assert_eq!(on.metrics.abs_rel, 0.0);
        assert_eq!(on.metrics.a1, 1.0);
        let cfg_off = EigenConfig {
            scaling: Scaling::None,
            ..Default::default()
        };
        let off = eigen_metrics(&pred, &gt, None, &cfg_off).unwrap();
        assert!(
            (off.metrics.abs_rel - 1.0).abs() < 1e-6,
            "{}",
            off.metrics.abs_rel
        );
        assert_eq!(off.metrics.a1, 0.0);
        let fixed = EigenConfig {
            scaling: Scaling::Fixed(0.5),
            ..Default::default()
        };
        assert_eq!(
            eigen_metrics(&pred, &gt, None, &fixed)
                .unwrap()
                .metrics
                .abs_rel,
            0.0
        );
    }

    #[test]
    fn lidar_median_scaling_uses_only_lidar_pixels() {
        let size = ImageSize::new(64, 40);
        let gt = gt_ramp(size);
        let pred = gt.scaled(3.0);
        // LiDAR on a few pixels only, inside the crop, agreeing with GT.
        let crop = CropRule::Garg.crop_for(size);
        let mut lidar = DepthMap::zeros(size);
        for col in (crop.left..crop.right).step_by(5) {
            lidar.set(crop.top + 2, col, gt.get(crop.top + 2, col));
        }
        let cfg = EigenConfig {
            scaling: Scaling::MedianLidar,
            ..Default::default()
        };
        let r = eigen_metrics(&pred, &gt, Some(&lidar), &cfg).unwrap();
        assert!((r.ratio - 1.0 / 3.0).abs() < 1e-6);
        assert!(r.metrics.abs_rel < 1e-6);
        assert!(matches!(
            eigen_metrics(&pred, &gt, None, &cfg),
            Err(MetricsError::MissingLidar)
        ));
        let empty = DepthMap::zeros(size);
        assert!(matches!(
            eigen_metrics(&pred, &gt, Some(&empty), &cfg),
            Err(MetricsError::EmptyMask { .. })
        ));
    }

    #[test]
    fn empty_mask_is_an_error_not_nan() {
        let size = ImageSize::new(64, 40);
        let gt = DepthMap::zeros(size);
        let pred = gt_ramp(size);
        let err = eigen_metrics(&pred, &gt, None, &EigenConfig::default()).unwrap_err();
        assert!(matches!(err, MetricsError::EmptyMask { .. }), "{err}");
        assert!(compute_eigen_errors(&[], &[]).is_err());
    }

    #[test]
    fn clamps_apply_after_scaling() {
        let size = ImageSize::new(64, 40);
        let gt = gt_ramp(size);
        let pred = DepthMap::from_vec(size, vec![500.0; size.area()]).unwrap();
        let cfg = EigenConfig {
            scaling: Scaling::None,
            ..Default::default()
        };
        let r = eigen_metrics(&pred, &gt, None, &cfg).unwrap();
        // Every prediction becomes 80 m: rmse equals √mean((g − 80)²) over the masked GT.
        let crop = cfg.crop.crop_for(size);
        let mut se = 0.0f64;
        let mut n = 0usize;
        for row in crop.top..crop.bottom {
            for col in crop.left..crop.right {
                let g = gt.get(row, col) as f64;
                se += (g - 80.0).powi(2);
                n += 1;
            }
        }
        assert_eq!(r.n, n);
        assert!((r.metrics.rmse - (se / n as f64).sqrt()).abs() < 1e-4);
    }

    #[test]
    fn nan_prediction_and_bad_sizes_are_errors() {
        let size = ImageSize::new(64, 40);
        let gt = gt_ramp(size);
        let crop = CropRule::Garg.crop_for(size);
        let mut pred = gt.clone();
        pred.set(crop.top, crop.left, f32::NAN);
        let cfg = EigenConfig {
            scaling: Scaling::None,
            ..Default::default()
        };
        let err = eigen_metrics(&pred, &gt, None, &cfg).unwrap_err();
        assert!(
            matches!(err, MetricsError::NanPrediction { count: 1, row, col } if row == crop.top && col == crop.left),
            "{err}"
        );
        let small = DepthMap::zeros(ImageSize::new(10, 10));
        assert!(matches!(
            eigen_metrics(&small, &gt, None, &cfg),
            Err(MetricsError::SizeMismatch { .. })
        ));
        let bad = EigenConfig {
            min_depth: 80.0,
            max_depth: 1.0,
            ..Default::default()
        };
        assert!(eigen_metrics(&gt, &gt, None, &bad).is_err());
    }
}
