//! The library crates' typed errors as Python exceptions, with the messages the CLI prints.
//!
//! Bad arrays, arguments and file contents are `ValueError`; a missing file is
//! `FileNotFoundError` and any other I/O failure `OSError` (both with the path in the message);
//! a sample index past the end is `IndexError`; whatever is left (internal states a user cannot
//! cause) is `RuntimeError`.

use fd_data::DataError;
use fd_gdc::GdcError;
use fd_geom::GeomError;
use fd_kitti::KittiError;
use fd_metrics::MetricsError;
use pyo3::exceptions::{
    PyFileNotFoundError, PyIndexError, PyOSError, PyRuntimeError, PyValueError,
};
use pyo3::PyErr;

/// A `ValueError` with `message`.
pub(crate) fn value_error(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}

/// The exception for a KITTI reader or writer error.
pub(crate) fn kitti(e: KittiError) -> PyErr {
    let message = e.to_string();
    match &e {
        KittiError::Missing { .. } => PyFileNotFoundError::new_err(message),
        KittiError::Io { cause, .. } if cause.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(message)
        }
        KittiError::Io { .. } | KittiError::Locked { .. } => PyOSError::new_err(message),
        KittiError::Parse { .. }
        | KittiError::MissingKey { .. }
        | KittiError::CalibShape { .. }
        | KittiError::Malformed { .. }
        | KittiError::InSplit { .. } => PyValueError::new_err(message),
        _ => PyRuntimeError::new_err(message),
    }
}

/// The exception for a geometry error (always a bad argument or input).
pub(crate) fn geom(e: GeomError) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// The exception for a GDC error.
pub(crate) fn gdc(e: GdcError) -> PyErr {
    let message = e.to_string();
    match &e {
        GdcError::SizeMismatch { .. }
        | GdcError::SubsampleMaskSize { .. }
        | GdcError::NonFinite { .. }
        | GdcError::InvalidCalibration(_)
        | GdcError::InvalidParameter(_) => PyValueError::new_err(message),
        _ => PyRuntimeError::new_err(message),
    }
}

/// The exception for a metrics error.
pub(crate) fn metrics(e: MetricsError) -> PyErr {
    let message = e.to_string();
    match &e {
        MetricsError::EmptyMask { .. }
        | MetricsError::SizeMismatch { .. }
        | MetricsError::MissingLidar
        | MetricsError::InvalidParameter(_)
        | MetricsError::NanPrediction { .. }
        | MetricsError::BadScaleRatio { .. } => PyValueError::new_err(message),
        _ => PyRuntimeError::new_err(message),
    }
}

/// The exception for a training-sample error: the file's own exception for KITTI data, so a
/// missing image is `FileNotFoundError` naming it.
pub(crate) fn data(e: DataError) -> PyErr {
    match e {
        DataError::Kitti(e) => kitti(e),
        DataError::Geom(e) => geom(e),
        DataError::OutOfRange { .. } => PyIndexError::new_err(e.to_string()),
        DataError::InvalidSetting { .. }
        | DataError::NoFrames { .. }
        | DataError::Sample { .. } => PyValueError::new_err(e.to_string()),
        _ => PyRuntimeError::new_err(e.to_string()),
    }
}

/// Issues a Python `RuntimeWarning`.
pub(crate) fn warn(py: pyo3::Python<'_>, message: &str) -> pyo3::PyResult<()> {
    let category = py.get_type::<pyo3::exceptions::PyRuntimeWarning>();
    let message = std::ffi::CString::new(message.replace('\0', " "))
        .map_err(|e| value_error(e.to_string()))?;
    PyErr::warn(py, &category, &message, 1)
}
