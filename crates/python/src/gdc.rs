//! Graph-based depth correction: one frame, a batch on every core, and the entry point of the
//! Pseudo-LiDAR++ drop-in (`fusiondepth.compat.plpp`).

use crate::{arrays, errors};
use fd_gdc::{GdcCalib, GdcFrame, GdcOutput, GdcParams, GdcSolver, GdcStatus};
use fd_geom::DepthMap;
use numpy::ndarray::Array2;
use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

/// The parameter set of a `preset` name (the CLI's `--params`).
fn preset_params(preset: &str) -> PyResult<GdcParams> {
    match preset {
        "beams" => Ok(GdcParams::fusiondepth_beams()),
        "random" => Ok(GdcParams::fusiondepth_random()),
        "completion" => Ok(GdcParams::completion()),
        _ => Err(errors::value_error(format!(
            "preset must be \"beams\", \"random\" or \"completion\", got {preset:?}"
        ))),
    }
}

/// `params` with the solver a `solver` argument names; `None` keeps fd-gdc's default (`fast`).
fn with_solver(params: GdcParams, solver: Option<&str>) -> PyResult<GdcParams> {
    let Some(name) = solver else {
        return Ok(params);
    };
    match GdcSolver::from_name(name) {
        Some(solver) => Ok(GdcParams { solver, ..params }),
        None => Err(errors::value_error(format!(
            "solver must be \"fast\" or \"reference\" (or None for fd-gdc's default), got {name:?}"
        ))),
    }
}

/// A preset adjusted by the optional keyword arguments of `gdc` / `gdc_batch`.
fn params_from(
    preset: &str,
    solver: Option<&str>,
    k: Option<usize>,
    recon_tol: Option<f64>,
    consider_range_deg: Option<(f64, f64)>,
    max_iters: Option<usize>,
) -> PyResult<GdcParams> {
    let mut params = with_solver(preset_params(preset)?, solver)?;
    if let Some(k) = k {
        params.k = k;
    }
    if let Some(tol) = recon_tol {
        params.recon_tol = tol;
    }
    if let Some(range) = consider_range_deg {
        params.consider_range_deg = range;
    }
    if max_iters.is_some() {
        params.max_iters = max_iters;
    }
    params.validate().map_err(errors::gdc)?;
    Ok(params)
}

/// The calibration of a `P` argument: a (3, 4) float64 rectified projection of the image the
/// maps belong to (already scaled or cropped like the maps).
fn calib_of(p: &Bound<'_, PyAny>) -> PyResult<GdcCalib> {
    let p = arrays::matrix::<3, 4>(p, "P")?;
    GdcCalib::from_p_rect(&p).map_err(errors::gdc)
}

fn status_name(status: GdcStatus) -> &'static str {
    match status {
        GdcStatus::Corrected => "corrected",
        GdcStatus::NoAnchors => "no_anchors",
        GdcStatus::NoFreePoints => "no_free_points",
        GdcStatus::TooFewPoints => "too_few_points",
    }
}

/// What a correction did, as a dict.
fn info_dict<'py>(py: Python<'py>, out: &GdcOutput) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("status", status_name(out.status))?;
    d.set_item("iterations", out.cg.iterations)?;
    d.set_item("converged", out.cg.converged)?;
    d.set_item("relative_residual", out.cg.relative_residual())?;
    d.set_item("n_free", out.masks.free_count())?;
    d.set_item("n_anchors", out.masks.anchor_count())?;
    d.set_item("degenerate_rows", out.degenerate_rows)?;
    d.set_item("time_s", out.timings.total.as_secs_f64())?;
    Ok(d)
}

/// Corrects a dense depth prediction with sparse LiDAR by GDC (Pseudo-LiDAR++), as
/// `fusiondepth gdc` does for one frame: float32 (H, W) metres.
#[pyfunction]
#[pyo3(signature = (
    pred_m, lidar_m, P, preset="beams", solver=None, *, k=None, recon_tol=None,
    consider_range_deg=None, max_iters=None, return_info=false
))]
#[allow(non_snake_case, clippy::too_many_arguments)]
pub(crate) fn gdc<'py>(
    py: Python<'py>,
    pred_m: &Bound<'py, PyAny>,
    lidar_m: &Bound<'py, PyAny>,
    P: &Bound<'py, PyAny>,
    preset: &str,
    solver: Option<&str>,
    k: Option<usize>,
    recon_tol: Option<f64>,
    consider_range_deg: Option<(f64, f64)>,
    max_iters: Option<usize>,
    return_info: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let params = params_from(preset, solver, k, recon_tol, consider_range_deg, max_iters)?;
    let pred = arrays::depth_map(pred_m, "pred_m")?;
    let lidar = arrays::depth_map(lidar_m, "lidar_m")?;
    let calib = calib_of(P)?;
    let out = py
        .detach(|| fd_gdc::correct(&pred, &lidar, &calib, &params))
        .map_err(errors::gdc)?;
    result(py, out, return_info)
}

/// The corrected map, or `(map, info)`.
fn result<'py>(py: Python<'py>, out: GdcOutput, return_info: bool) -> PyResult<Bound<'py, PyAny>> {
    let info = return_info.then(|| info_dict(py, &out)).transpose()?;
    let depth = arrays::depth_map_to_py(py, out.depth_m).into_any();
    match info {
        None => Ok(depth),
        Some(info) => Ok((depth, info).into_pyobject(py)?.into_any()),
    }
}

/// [`gdc`] over many frames in parallel on every core (rayon; `RAYON_NUM_THREADS` caps it),
/// results in input order. `P` is one matrix for all frames or a sequence of one per frame.
#[pyfunction]
#[pyo3(signature = (
    preds_m, lidars_m, P, preset="beams", solver=None, *, k=None, recon_tol=None,
    consider_range_deg=None, max_iters=None
))]
#[allow(non_snake_case, clippy::too_many_arguments)]
pub(crate) fn gdc_batch<'py>(
    py: Python<'py>,
    preds_m: Vec<Bound<'py, PyAny>>,
    lidars_m: Vec<Bound<'py, PyAny>>,
    P: &Bound<'py, PyAny>,
    preset: &str,
    solver: Option<&str>,
    k: Option<usize>,
    recon_tol: Option<f64>,
    consider_range_deg: Option<(f64, f64)>,
    max_iters: Option<usize>,
) -> PyResult<Bound<'py, PyList>> {
    let params = params_from(preset, solver, k, recon_tol, consider_range_deg, max_iters)?;
    if preds_m.len() != lidars_m.len() {
        return Err(errors::value_error(format!(
            "preds_m has {} frames but lidars_m has {}",
            preds_m.len(),
            lidars_m.len()
        )));
    }
    let n = preds_m.len();
    let calibs: Vec<GdcCalib> = if P.cast::<numpy::PyUntypedArray>().is_ok() {
        vec![calib_of(P)?; n]
    } else {
        let list: Vec<Bound<'py, PyAny>> = P.extract().map_err(|_| {
            errors::value_error("P must be a (3, 4) float64 array or a sequence of them")
        })?;
        if list.len() != n {
            return Err(errors::value_error(format!(
                "P has {} matrices for {n} frames",
                list.len()
            )));
        }
        list.iter()
            .enumerate()
            .map(|(i, p)| calib_of(p).map_err(|e| frame_error(py, i, e)))
            .collect::<PyResult<_>>()?
    };
    let mut maps: Vec<(DepthMap, DepthMap)> = Vec::with_capacity(n);
    for (i, (p, l)) in preds_m.iter().zip(&lidars_m).enumerate() {
        let pred = arrays::depth_map(p, "pred_m").map_err(|e| frame_error(py, i, e))?;
        let lidar = arrays::depth_map(l, "lidar_m").map_err(|e| frame_error(py, i, e))?;
        maps.push((pred, lidar));
    }
    let outputs = py.detach(|| {
        let frames: Vec<GdcFrame<'_>> = maps
            .iter()
            .zip(&calibs)
            .map(|((pred, lidar), calib)| GdcFrame {
                pred_depth_m: pred,
                lidar_m: lidar,
                calib,
            })
            .collect();
        fd_gdc::correct_batch(&frames, &params)
    });
    let list = PyList::empty(py);
    for (i, out) in outputs.into_iter().enumerate() {
        let out = out.map_err(|e| frame_error(py, i, errors::gdc(e)))?;
        list.append(arrays::depth_map_to_py(py, out.depth_m))?;
    }
    Ok(list)
}

/// `err` with its message prefixed by the frame index, same exception type.
fn frame_error(py: Python<'_>, index: usize, err: PyErr) -> PyErr {
    let message = format!("frame {index}: {}", err.value(py));
    let ty = err.get_type(py);
    match ty.call1((message.clone(),)) {
        Ok(instance) => PyErr::from_value(instance),
        Err(_) => pyo3::exceptions::PyRuntimeError::new_err(message),
    }
}

/// The computation behind `fusiondepth.compat.plpp.GDC`: Pseudo-LiDAR++'s parameters, the
/// camera as its `Calibration` attributes `(f_u, f_v, c_u, c_v, b_x, b_y)`, and the optional
/// voxel-subsample mask. Returns `(depth_m, info, free_mask)`; pixels outside the subsample
/// mask are 0 here.
#[pyfunction]
#[pyo3(signature = (pred_m, lidar_m, camera, k, w_tol, recon_tol, consider_range_deg, subsample_mask=None))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn _gdc_plpp<'py>(
    py: Python<'py>,
    pred_m: &Bound<'py, PyAny>,
    lidar_m: &Bound<'py, PyAny>,
    camera: (f64, f64, f64, f64, f64, f64),
    k: usize,
    w_tol: f64,
    recon_tol: f64,
    consider_range_deg: (f64, f64),
    subsample_mask: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let (f_u, f_v, c_u, c_v, b_x, b_y) = camera;
    let calib = GdcCalib {
        f_u,
        f_v,
        c_u,
        c_v,
        b_x,
        b_y,
    };
    calib.validate().map_err(errors::gdc)?;
    let params = GdcParams {
        k,
        w_tol,
        recon_tol,
        consider_range_deg,
        subsample: subsample_mask.is_some(),
        ..GdcParams::default()
    };
    params.validate().map_err(errors::gdc)?;
    let pred = arrays::depth_map(pred_m, "pred_depth")?;
    let lidar = arrays::depth_map(lidar_m, "gt_depth")?;
    let mask = subsample_mask
        .map(|m| arrays::bool_mask(m, "subsample_mask", pred.size()))
        .transpose()?;
    let out = py
        .detach(|| match &mask {
            None => fd_gdc::correct(&pred, &lidar, &calib, &params),
            Some(mask) => fd_gdc::correct_subsampled(&pred, &lidar, &calib, &params, mask),
        })
        .map_err(errors::gdc)?;
    let size = out.depth_m.size();
    let free = Array2::from_shape_vec((size.height, size.width), out.masks.free.clone())
        .expect("one mask entry per pixel")
        .into_pyarray(py);
    let info = info_dict(py, &out)?;
    let depth = arrays::depth_map_to_py(py, out.depth_m);
    Ok((depth, info, free).into_pyobject(py)?.into_any())
}
