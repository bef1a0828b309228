//! numpy arguments in, numpy results out.
//!
//! Arguments are checked before any work (a numpy array, the dtype, the number of dimensions,
//! C order, alignment, finite values) and every failure is a `ValueError` naming the argument, so
//! a bad array never reaches code that could index out of bounds. Values are read in place and
//! copied once into the library type while the GIL is held (another Python thread cannot change
//! them during the work); results are handed to numpy without a copy.

use crate::errors::value_error;
use fd_geom::{DepthMap, ImageSize, PointCloud, VeloPoint};
use numpy::ndarray::Array2;
use numpy::{
    Element, IntoPyArray, PyArray2, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods,
    PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

/// `(3, 4)` as numpy prints a shape.
fn shape_text(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// The argument as a numpy array of element type `T` with `ndim` dimensions (any layout).
fn typed_array<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    ndim: usize,
    expected: &str,
    dtype_name: &str,
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    let py = obj.py();
    let Ok(untyped) = obj.cast::<PyUntypedArray>() else {
        return Err(value_error(format!(
            "{name} must be a numpy array of {dtype_name}, got {}",
            obj.get_type()
                .name()
                .map_or_else(|_| "an unknown type".to_string(), |n| n.to_string())
        )));
    };
    let dtype = untyped.dtype();
    if !dtype.is_equiv_to(&numpy::dtype::<T>(py)) {
        return Err(value_error(format!(
            "{name} must have dtype {dtype_name}, got {}; convert it with \
             {name}.astype(np.{dtype_name})",
            dtype
                .str()
                .map_or_else(|_| "another dtype".to_string(), |s| s.to_string()),
        )));
    }
    if untyped.ndim() != ndim {
        return Err(value_error(format!(
            "{name} must be a {ndim}-D array {expected}, got shape {}",
            shape_text(untyped.shape())
        )));
    }
    let typed = untyped
        .cast::<PyArrayDyn<T>>()
        .map_err(|e| value_error(format!("{name}: {e}")))?;
    Ok(typed.clone())
}

/// The values of a C-contiguous, aligned array of `ndim` dimensions, and its shape.
fn contiguous_values<T: Element + Copy>(
    obj: &Bound<'_, PyAny>,
    name: &str,
    ndim: usize,
    expected: &str,
    dtype_name: &str,
) -> PyResult<(Vec<usize>, Vec<T>)> {
    let array = typed_array::<T>(obj, name, ndim, expected, dtype_name)?;
    let shape = array.shape().to_vec();
    if !array.is_c_contiguous() {
        return Err(value_error(format!(
            "{name} is not C-contiguous (a slice, a transpose or Fortran order?); pass \
             np.ascontiguousarray({name})"
        )));
    }
    if !array.is_aligned() {
        return Err(value_error(format!(
            "{name} is not aligned in memory; pass a copy, np.array({name})"
        )));
    }
    let readonly = array
        .try_readonly()
        .map_err(|e| value_error(format!("{name}: {e}")))?;
    let values = readonly
        .as_slice()
        .map_err(|e| value_error(format!("{name}: {e}")))?
        .to_vec();
    Ok((shape, values))
}

/// Fails on the first NaN or ±∞ of a row-major `width`-column map, naming its pixel.
fn check_finite(name: &str, values: &[f32], width: usize) -> PyResult<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(value_error(format!(
            "{name} holds a non-finite value ({}) at row {}, column {}",
            values[i],
            i / width.max(1),
            i % width.max(1)
        ))),
    }
}

/// A 2-D float32 `(H, W)` map argument with finite values.
pub(crate) fn depth_map(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<DepthMap> {
    let (shape, values) = contiguous_values::<f32>(obj, name, 2, "(H, W)", "float32")?;
    let size = ImageSize::new(shape[1], shape[0]);
    check_finite(name, &values, size.width)?;
    DepthMap::from_vec(size, values).map_err(crate::errors::geom)
}

/// A bool `(H, W)` mask argument of the given size, row-major.
pub(crate) fn bool_mask(
    obj: &Bound<'_, PyAny>,
    name: &str,
    size: ImageSize,
) -> PyResult<Vec<bool>> {
    let (shape, values) = contiguous_values::<bool>(obj, name, 2, "(H, W)", "bool_")?;
    if shape != [size.height, size.width] {
        return Err(value_error(format!(
            "{name} must have the maps' shape ({}, {}), got {}",
            size.height,
            size.width,
            shape_text(&shape)
        )));
    }
    Ok(values)
}

/// A float32 `(N, 4)` scan argument (x, y, z, reflectance; velodyne frame, metres) with finite
/// coordinates: the readers drop non-finite points, an array handed in is refused instead.
pub(crate) fn scan(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<PointCloud> {
    let (shape, values) = contiguous_values::<f32>(obj, name, 2, "(N, 4)", "float32")?;
    if shape[1] != 4 {
        return Err(value_error(format!(
            "{name} must have shape (N, 4) (x, y, z, reflectance), got {}",
            shape_text(&shape)
        )));
    }
    let mut points: Vec<VeloPoint> = values
        .chunks_exact(4)
        .map(|p| [p[0], p[1], p[2], p[3]])
        .collect();
    // The CLI's rule (and `read_velodyne`'s): points with a NaN or infinite coordinate are
    // dropped and counted, in a RuntimeWarning.
    let before = points.len();
    points.retain(|p| p[..3].iter().all(|v| v.is_finite()));
    let dropped = before - points.len();
    if dropped > 0 {
        if points.is_empty() {
            return Err(value_error(format!(
                "{name} has no finite point (all {before} points have a non-finite coordinate)"
            )));
        }
        crate::errors::warn(
            obj.py(),
            &format!("{name}: dropped {dropped} of {before} points with non-finite coordinates"),
        )?;
    }
    Ok(PointCloud::new(points))
}

/// A float64 `(R, C)` matrix argument with finite entries (any memory layout).
pub(crate) fn matrix<const R: usize, const C: usize>(
    obj: &Bound<'_, PyAny>,
    name: &str,
) -> PyResult<[[f64; C]; R]> {
    let array = typed_array::<f64>(obj, name, 2, &format!("({R}, {C})"), "float64")?;
    if array.shape() != [R, C] {
        return Err(value_error(format!(
            "{name} must have shape ({R}, {C}), got {}",
            shape_text(array.shape())
        )));
    }
    let readonly = array
        .try_readonly()
        .map_err(|e| value_error(format!("{name}: {e}")))?;
    let view = readonly.as_array();
    let mut out = [[0.0; C]; R];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = view[[r, c]];
            if !v.is_finite() {
                return Err(value_error(format!(
                    "{name} holds a non-finite value ({v}) at [{r}, {c}]"
                )));
            }
        }
    }
    Ok(out)
}

/// A depth map as a float32 `(H, W)` array, without copying its values.
pub(crate) fn depth_map_to_py<'py>(py: Python<'py>, map: DepthMap) -> Bound<'py, PyArray2<f32>> {
    let (h, w) = (map.height(), map.width());
    Array2::from_shape_vec((h, w), map.into_vec())
        .expect("a DepthMap holds width × height values")
        .into_pyarray(py)
}

/// A point cloud as a float32 `(N, 4)` array.
pub(crate) fn cloud_to_py<'py>(py: Python<'py>, cloud: PointCloud) -> Bound<'py, PyArray2<f32>> {
    let n = cloud.len();
    let flat: Vec<f32> = cloud.points.into_iter().flatten().collect();
    Array2::from_shape_vec((n, 4), flat)
        .expect("4 values per point")
        .into_pyarray(py)
}

/// A matrix as a float64 array.
pub(crate) fn matrix_to_py<'py, const R: usize, const C: usize>(
    py: Python<'py>,
    m: impl Fn(usize, usize) -> f64,
) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((R, C), |(r, c)| m(r, c)).into_pyarray(py)
}

/// Largest side accepted for a size argument, in pixels: far above any camera, and small enough
/// that a map of it can be allocated.
const MAX_SIDE_PX: i64 = 1 << 15;

/// An `(H, W)` size argument: two integers in `1..=32768`.
pub(crate) fn size_hw(name: &str, (height, width): (i64, i64)) -> PyResult<ImageSize> {
    if !(1..=MAX_SIDE_PX).contains(&height) || !(1..=MAX_SIDE_PX).contains(&width) {
        return Err(value_error(format!(
            "{name} must be (H, W) with 1 <= H, W <= {MAX_SIDE_PX}, got ({height}, {width})"
        )));
    }
    Ok(ImageSize::new(width as usize, height as usize))
}
