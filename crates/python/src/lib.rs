//! `fusiondepth._native`: the Python extension module of fusiondepth (PyO3 + rust-numpy, abi3).
//!
//! Thin wrappers over the library crates: arguments are checked and converted in `arrays`,
//! the work runs with the GIL released, and library errors become Python exceptions with the
//! CLI's messages (`errors`). The Python package `fusiondepth` re-exports these functions and
//! adds `fusiondepth.compat.plpp`, a drop-in for Pseudo-LiDAR++'s `GDC()`, and
//! `fusiondepth.data`, the training samples (`data`).

mod arrays;
mod data;
mod errors;
mod gdc;
mod kitti;
mod lidar;
mod metrics;

use pyo3::prelude::*;

/// The module's functions and classes.
#[pymodule]
#[pyo3(name = "_native")]
fn native_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<kitti::Calibration>()?;
    m.add_class::<data::KittiTriplets>()?;
    m.add_function(wrap_pyfunction!(kitti::read_calib, m)?)?;
    m.add_function(wrap_pyfunction!(kitti::read_velodyne, m)?)?;
    m.add_function(wrap_pyfunction!(kitti::write_velodyne, m)?)?;
    m.add_function(wrap_pyfunction!(kitti::read_depth_png, m)?)?;
    m.add_function(wrap_pyfunction!(kitti::write_depth_png, m)?)?;
    m.add_function(wrap_pyfunction!(lidar::sparsify, m)?)?;
    m.add_function(wrap_pyfunction!(lidar::project, m)?)?;
    m.add_function(wrap_pyfunction!(lidar::lidar_map, m)?)?;
    m.add_function(wrap_pyfunction!(lidar::pdr, m)?)?;
    m.add_function(wrap_pyfunction!(gdc::gdc, m)?)?;
    m.add_function(wrap_pyfunction!(gdc::gdc_batch, m)?)?;
    m.add_function(wrap_pyfunction!(gdc::_gdc_plpp, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::eigen_metrics, m)?)?;
    m.add_function(wrap_pyfunction!(metrics::completion_metrics, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
