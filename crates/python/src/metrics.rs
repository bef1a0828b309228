//! Depth metrics of one image: the Eigen protocol and the KITTI depth-completion metrics.

use crate::{arrays, errors};
use fd_metrics::{CompletionConfig, CropRule, EigenConfig, MetricSet, Scaling};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// The metrics of one image as a dict, with the scale ratio applied and the pixel count.
fn metrics_dict<'py, M: MetricSet>(
    py: Python<'py>,
    eval: &fd_metrics::ImageEval<M>,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (name, value) in M::NAMES.iter().zip(eval.metrics.values()) {
        d.set_item(*name, value)?;
    }
    d.set_item("ratio", f64::from(eval.ratio))?;
    d.set_item("n_pixels", eval.n)?;
    Ok(d)
}

/// The Eigen metrics of one image (`fusiondepth eval`): GT and prediction in metres at the same
/// size, Garg crop, depths in (1e-3, 80) m, the chosen scaling.
#[pyfunction]
#[pyo3(signature = (gt_m, pred_m, scaling="median", crop="garg", lidar_m=None, min_depth=1e-3, max_depth=80.0))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn eigen_metrics<'py>(
    py: Python<'py>,
    gt_m: &Bound<'py, PyAny>,
    pred_m: &Bound<'py, PyAny>,
    scaling: &str,
    crop: &str,
    lidar_m: Option<&Bound<'py, PyAny>>,
    min_depth: f32,
    max_depth: f32,
) -> PyResult<Bound<'py, PyDict>> {
    let scaling = match scaling {
        "median" => Scaling::MedianGt,
        "none" => Scaling::None,
        "lidar" => Scaling::MedianLidar,
        _ => {
            return Err(errors::value_error(format!(
                "scaling must be \"median\", \"none\" or \"lidar\", got {scaling:?}"
            )))
        }
    };
    let crop = match crop {
        "garg" => CropRule::Garg,
        "eigen" => CropRule::Eigen,
        "none" => CropRule::None,
        _ => {
            return Err(errors::value_error(format!(
                "crop must be \"garg\", \"eigen\" or \"none\", got {crop:?}"
            )))
        }
    };
    if scaling == Scaling::MedianLidar && lidar_m.is_none() {
        return Err(errors::value_error("scaling=\"lidar\" needs lidar_m"));
    }
    let gt = arrays::depth_map(gt_m, "gt_m")?;
    let pred = arrays::depth_map(pred_m, "pred_m")?;
    let lidar = match lidar_m {
        Some(l) if scaling == Scaling::MedianLidar => Some(arrays::depth_map(l, "lidar_m")?),
        _ => None,
    };
    let config = EigenConfig {
        crop,
        min_depth,
        max_depth,
        scaling,
    };
    let eval = py
        .detach(|| fd_metrics::eigen_metrics(&pred, &gt, lidar.as_ref(), &config))
        .map_err(errors::metrics)?;
    metrics_dict(py, &eval)
}

/// The KITTI depth-completion metrics of one image (`fusiondepth eval --completion`): GT and
/// prediction in metres at the same size; RMSE/MAE in mm, iRMSE/iMAE in 1/km.
#[pyfunction]
#[pyo3(signature = (gt_m, pred_m, scaling="median"))]
pub(crate) fn completion_metrics<'py>(
    py: Python<'py>,
    gt_m: &Bound<'py, PyAny>,
    pred_m: &Bound<'py, PyAny>,
    scaling: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let median_scaling = match scaling {
        "median" => true,
        "none" => false,
        _ => {
            return Err(errors::value_error(format!(
                "completion evaluation supports scaling \"median\" or \"none\", got {scaling:?}"
            )))
        }
    };
    let gt = arrays::depth_map(gt_m, "gt_m")?;
    let pred = arrays::depth_map(pred_m, "pred_m")?;
    let config = CompletionConfig {
        median_scaling,
        ..CompletionConfig::default()
    };
    let eval = py
        .detach(|| fd_metrics::completion_metrics(&pred, &gt, &config))
        .map_err(errors::metrics)?;
    metrics_dict(py, &eval)
}
