//! KITTI readers and writers: calibration, velodyne scans, depth PNGs.

use crate::arrays;
use crate::errors;
use fd_kitti::{Calibration as KittiCalibration, Camera};
use numpy::PyArray2;
use pyo3::prelude::*;
use std::path::PathBuf;

/// The KITTI camera of index `cam` (0, 1: grey pair; 2, 3: colour pair).
pub(crate) fn camera(cam: i64) -> PyResult<Camera> {
    match cam {
        0 => Ok(Camera::Gray0),
        1 => Ok(Camera::Gray1),
        2 => Ok(Camera::Left),
        3 => Ok(Camera::Right),
        _ => Err(errors::value_error(format!(
            "cam must be a KITTI camera index 0, 1, 2 or 3, got {cam}"
        ))),
    }
}

/// The calibration of a KITTI raw date folder (`calib_cam_to_cam.txt`, `calib_velo_to_cam.txt`).
#[pyclass(name = "Calibration", module = "fusiondepth", frozen)]
pub(crate) struct Calibration {
    pub(crate) inner: KittiCalibration,
}

impl Calibration {
    fn p_rect<'py>(&self, py: Python<'py>, cam: i64) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let c = self.inner.camera(camera(cam)?).map_err(errors::kitti)?;
        Ok(arrays::matrix_to_py::<3, 4>(py, |r, k| c.p_rect[(r, k)]))
    }
}

#[pymethods]
impl Calibration {
    /// `P_rect_00` (3, 4): rectified camera-0 coordinates → pixels of camera 0.
    #[getter(P_rect_00)]
    fn p_rect_00<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        self.p_rect(py, 0)
    }

    /// `P_rect_01` (3, 4).
    #[getter(P_rect_01)]
    fn p_rect_01<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        self.p_rect(py, 1)
    }

    /// `P_rect_02` (3, 4): the left colour camera (`image_02`).
    #[getter(P_rect_02)]
    fn p_rect_02<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        self.p_rect(py, 2)
    }

    /// `P_rect_03` (3, 4): the right colour camera (`image_03`).
    #[getter(P_rect_03)]
    fn p_rect_03<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        self.p_rect(py, 3)
    }

    /// `R_rect_00` (3, 3): camera 0 → rectified camera 0.
    #[getter(R_rect_00)]
    fn r_rect_00<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        arrays::matrix_to_py::<3, 3>(py, |r, c| self.inner.r_rect_00[(r, c)])
    }

    /// `[R | T]` of `calib_velo_to_cam.txt` as a (4, 4) matrix: velodyne → camera 0 (metres).
    #[getter]
    fn cam0_from_velo<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        arrays::matrix_to_py::<4, 4>(py, |r, c| self.inner.cam0_from_velo[(r, c)])
    }

    /// The KITTI indices of the cameras the file describes (with `P_rect_0X` and `S_rect_0X`).
    #[getter]
    fn cameras(&self) -> Vec<usize> {
        (0..4)
            .filter(|&i| self.inner.cameras[i].is_some())
            .collect()
    }

    /// `S_rect_0X` of camera `cam` as `(H, W)` in pixels.
    #[pyo3(signature = (cam=2))]
    fn image_size(&self, cam: i64) -> PyResult<(usize, usize)> {
        let c = self.inner.camera(camera(cam)?).map_err(errors::kitti)?;
        Ok((c.size.height, c.size.width))
    }

    /// `P_rect_0X · R_rect_00 · [R|T]` (3, 4): velodyne points (metres) → homogeneous pixels of
    /// camera `cam`, composed exactly as monodepth2's `generate_depth_map` does.
    #[pyo3(signature = (cam=2))]
    fn image_from_velo<'py>(
        &self,
        py: Python<'py>,
        cam: i64,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let m = self
            .inner
            .image_from_velo(camera(cam)?)
            .map_err(errors::kitti)?;
        Ok(arrays::matrix_to_py::<3, 4>(py, |r, c| m[(r, c)]))
    }

    fn __repr__(&self) -> String {
        format!(
            "Calibration(cameras={:?}, file='{}')",
            self.cameras(),
            self.inner.cam_to_cam_path.display()
        )
    }
}

/// Reads the calibration of a KITTI raw date folder (e.g. `kitti_data/2011_09_26`).
#[pyfunction]
pub(crate) fn read_calib(py: Python<'_>, date_dir: PathBuf) -> PyResult<Calibration> {
    let inner = py
        .detach(|| KittiCalibration::load_dir(&date_dir))
        .map_err(errors::kitti)?;
    Ok(Calibration { inner })
}

/// Reads a KITTI velodyne `.bin` as a float32 (N, 4) array (x, y, z, reflectance; velodyne
/// frame, metres). Points with a non-finite coordinate are dropped with a warning.
#[pyfunction]
pub(crate) fn read_velodyne(py: Python<'_>, path: PathBuf) -> PyResult<Bound<'_, PyArray2<f32>>> {
    let scan = py
        .detach(|| fd_kitti::velodyne::read_bin(&path))
        .map_err(errors::kitti)?;
    if scan.dropped_nonfinite > 0 {
        errors::warn(
            py,
            &format!(
                "{}: dropped {} points with non-finite coordinates",
                path.display(),
                scan.dropped_nonfinite
            ),
        )?;
    }
    Ok(arrays::cloud_to_py(py, scan.cloud))
}

/// Writes a float32 (N, 4) scan as a KITTI velodyne `.bin`, atomically.
#[pyfunction]
pub(crate) fn write_velodyne(
    py: Python<'_>,
    path: PathBuf,
    scan: &Bound<'_, PyAny>,
) -> PyResult<()> {
    let cloud = arrays::scan(scan, "scan")?;
    py.detach(|| fd_kitti::velodyne::write_bin(&path, &cloud))
        .map_err(errors::kitti)
}

/// Reads a KITTI depth PNG (16-bit grey, metres × 256) as float32 metres, 0 = no value.
#[pyfunction]
pub(crate) fn read_depth_png(py: Python<'_>, path: PathBuf) -> PyResult<Bound<'_, PyArray2<f32>>> {
    let map = py
        .detach(|| fd_kitti::depth_io::read_depth_png(&path))
        .map_err(errors::kitti)?;
    Ok(arrays::depth_map_to_py(py, map))
}

/// Writes float32 metres as a KITTI depth PNG, atomically; depths above 255.996 m are clamped
/// and negative ones stored as 0, each with a warning.
#[pyfunction]
pub(crate) fn write_depth_png(
    py: Python<'_>,
    path: PathBuf,
    depth_m: &Bound<'_, PyAny>,
) -> PyResult<()> {
    let map = arrays::depth_map(depth_m, "depth_m")?;
    let report = py
        .detach(|| fd_kitti::depth_io::write_depth_png(&path, &map))
        .map_err(errors::kitti)?;
    if report.clamped > 0 {
        errors::warn(
            py,
            &format!(
                "{}: {} pixels deeper than {} m clamped to the KITTI PNG maximum",
                path.display(),
                report.clamped,
                fd_kitti::depth_io::KITTI_DEPTH_MAX_M
            ),
        )?;
    }
    if report.invalidated > 0 {
        errors::warn(
            py,
            &format!(
                "{}: {} negative pixels written as 0 (no value)",
                path.display(),
                report.invalidated
            ),
        )?;
    }
    Ok(())
}

/// `image_from_velo` and the native image size of a `calib` argument: a [`Calibration`] (camera
/// `cam`), or a (3, 4) float64 matrix with an explicit `native_size`.
pub(crate) fn projection_of(
    calib: &Bound<'_, PyAny>,
    cam: i64,
    native_size: Option<(i64, i64)>,
    size_name: &str,
) -> PyResult<(nalgebra::Matrix3x4<f64>, fd_geom::ImageSize)> {
    if let Ok(c) = calib.cast::<Calibration>() {
        let c = c.get();
        let cam = camera(cam)?;
        let m = c.inner.image_from_velo(cam).map_err(errors::kitti)?;
        let size = match native_size {
            Some(hw) => arrays::size_hw(size_name, hw)?,
            None => c.inner.camera(cam).map_err(errors::kitti)?.size,
        };
        return Ok((m, size));
    }
    if calib.cast::<numpy::PyUntypedArray>().is_err() {
        return Err(errors::value_error(format!(
            "calib must be a fusiondepth.Calibration (read_calib) or a (3, 4) float64 \
             image_from_velo matrix, got {}",
            calib
                .get_type()
                .name()
                .map_or_else(|_| "an unknown type".to_string(), |n| n.to_string())
        )));
    }
    let m = arrays::matrix::<3, 4>(calib, "calib")?;
    let Some(hw) = native_size else {
        return Err(errors::value_error(format!(
            "{size_name} is required when calib is a matrix (the image size it projects into)"
        )));
    };
    let size = arrays::size_hw(size_name, hw)?;
    Ok((nalgebra::Matrix3x4::from_fn(|r, c| m[r][c]), size))
}
