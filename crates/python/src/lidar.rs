//! LiDAR preprocessing: beam sampling, projection, network-resolution maps, PDR.

use crate::{arrays, errors, kitti};
use fd_geom::lidar_map::{lidar_map as build_lidar_map, LidarAlignment, LidarMapOptions};
use fd_geom::pdr::{PdrBuilder, PdrMode, PdrWindow};
use fd_geom::projection::{project_velodyne, DepthKind, PixelConvention, ProjectionOptions};
use fd_geom::sparsify::{BeamRows, BeamSampler, BeamSelection};
use fd_geom::DepthMap;
use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyArray2, PyArray3};
use pyo3::prelude::*;
use pyo3::types::PyString;

/// The named beam sets of `fusiondepth sparsify --beams`.
fn preset_rows(name: &str) -> PyResult<BeamRows> {
    match name {
        "fusiondepth" => Ok(BeamRows::FUSIONDEPTH),
        "paper" => Ok(BeamRows::PAPER),
        "one" => Ok(BeamRows::ONE),
        "two" => Ok(BeamRows::TWO),
        "three" => Ok(BeamRows::THREE),
        _ => Err(errors::value_error(format!(
            "unknown beam set {name:?}; use \"fusiondepth\", \"paper\", \"one\", \"two\", \
             \"three\" or a sequence of grid rows"
        ))),
    }
}

/// The selection of `sparsify`'s `rows` / `random` / `seed` arguments, as the CLI's flags.
pub(crate) fn selection(
    rows: Option<&Bound<'_, PyAny>>,
    random: Option<i64>,
    seed: u64,
) -> PyResult<BeamSelection> {
    if let Some(points) = random {
        if rows.is_some() {
            return Err(errors::value_error("give either rows or random, not both"));
        }
        if points < 1 {
            return Err(errors::value_error(format!(
                "random must be at least 1, got {points}"
            )));
        }
        return Ok(BeamSelection::Random {
            points: points as usize,
            seed,
        });
    }
    let rows = match rows {
        None => BeamRows::FUSIONDEPTH,
        Some(r) if r.is_instance_of::<PyString>() => preset_rows(&r.extract::<String>()?)?,
        Some(r) => {
            let list: Vec<i64> = r.extract().map_err(|_| {
                errors::value_error(
                    "rows must be a sequence of grid row indices (e.g. (2, 7, 12, 16)) or a beam \
                     set name",
                )
            })?;
            if let Some(bad) = list.iter().find(|&&v| v < 0) {
                return Err(errors::value_error(format!(
                    "beam rows must be non-negative, got {bad} in {list:?}"
                )));
            }
            BeamRows::new(list.into_iter().map(|v| v as usize).collect()).map_err(errors::geom)?
        }
    };
    Ok(BeamSelection::Rows(rows))
}

/// Samples a few beams (or random points) of a velodyne scan on the official 64×1024 angular
/// grid; the float32 (M, 4) result is what `fusiondepth sparsify` writes.
#[pyfunction]
#[pyo3(signature = (scan, rows=None, *, random=None, seed=0))]
pub(crate) fn sparsify<'py>(
    py: Python<'py>,
    scan: &Bound<'py, PyAny>,
    rows: Option<&Bound<'py, PyAny>>,
    random: Option<i64>,
    seed: u64,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let cloud = arrays::scan(scan, "scan")?;
    let sampler = BeamSampler::new(selection(rows, random, seed)?).map_err(errors::geom)?;
    let sparse = py.detach(|| sampler.sample(&cloud));
    Ok(arrays::cloud_to_py(py, sparse))
}

/// The projection options of `depth` / `pixel` argument strings.
fn projection_options(depth: &str, pixel: &str) -> PyResult<ProjectionOptions> {
    let depth = match depth {
        "camera_z" => DepthKind::CameraZ,
        "velo_x" => DepthKind::VeloX,
        _ => {
            return Err(errors::value_error(format!(
                "depth must be \"camera_z\" or \"velo_x\", got {depth:?}"
            )))
        }
    };
    let pixel = match pixel {
        "devkit" => PixelConvention::KittiDevkit,
        "centered" => PixelConvention::Centered,
        _ => {
            return Err(errors::value_error(format!(
                "pixel must be \"devkit\" or \"centered\", got {pixel:?}"
            )))
        }
    };
    Ok(ProjectionOptions { depth, pixel })
}

/// Projects a velodyne scan into camera `cam`'s image: a float32 (H, W) map in metres, 0 = no
/// return, nearest point per pixel (`fusiondepth project`).
#[pyfunction]
#[pyo3(signature = (scan, calib, cam=2, size=None, depth="camera_z", pixel="devkit", flip=false))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn project<'py>(
    py: Python<'py>,
    scan: &Bound<'py, PyAny>,
    calib: &Bound<'py, PyAny>,
    cam: i64,
    size: Option<(i64, i64)>,
    depth: &str,
    pixel: &str,
    flip: bool,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let cloud = arrays::scan(scan, "scan")?;
    let (image_from_velo, size) = kitti::projection_of(calib, cam, size, "size")?;
    let opts = projection_options(depth, pixel)?;
    let map = py.detach(|| {
        let sparse = project_velodyne(&cloud, &image_from_velo, size, &opts);
        let sparse = if flip { sparse.flipped_lr() } else { sparse };
        sparse.to_depth_map()
    });
    Ok(arrays::depth_map_to_py(py, map))
}

/// The LiDAR placement of an `alignment` argument ("pad": official pad and max-pool).
pub(crate) fn lidar_alignment(alignment: &str) -> PyResult<LidarAlignment> {
    match alignment {
        "pad" => Ok(LidarAlignment::Pad),
        "aligned" => Ok(LidarAlignment::Aligned),
        _ => Err(errors::value_error(format!(
            "alignment must be \"pad\" or \"aligned\", got {alignment:?}"
        ))),
    }
}

/// The sparse LiDAR map at network resolution (`fusiondepth project --net-size`): float32
/// (h, w) metres, from the scan projected into camera `cam`'s native image.
#[pyfunction]
#[pyo3(signature = (
    scan, calib, cam=2, net_size=(192, 640), alignment="pad", depth="camera_z", pixel="devkit",
    native_size=None, flip=false
))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn lidar_map<'py>(
    py: Python<'py>,
    scan: &Bound<'py, PyAny>,
    calib: &Bound<'py, PyAny>,
    cam: i64,
    net_size: (i64, i64),
    alignment: &str,
    depth: &str,
    pixel: &str,
    native_size: Option<(i64, i64)>,
    flip: bool,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let cloud = arrays::scan(scan, "scan")?;
    let (image_from_velo, native) = kitti::projection_of(calib, cam, native_size, "native_size")?;
    let opts = LidarMapOptions {
        net_size: arrays::size_hw("net_size", net_size)?,
        alignment: lidar_alignment(alignment)?,
        projection: projection_options(depth, pixel)?,
    };
    let map = py
        .detach(|| build_lidar_map(&cloud, &image_from_velo, native, &opts, flip))
        .map_err(errors::geom)?;
    Ok(arrays::depth_map_to_py(py, map.to_depth_map()))
}

/// The centre window of a `window` argument for a map of `size`.
fn pdr_window(window: &Bound<'_, PyAny>, size: fd_geom::ImageSize) -> PyResult<PdrWindow> {
    if window.is_instance_of::<PyString>() {
        return match window.extract::<String>()?.as_str() {
            "official" => Ok(PdrWindow::official_for(size)),
            "full" => Ok(PdrWindow::FULL),
            other => Err(errors::value_error(format!(
                "window must be \"official\", \"full\" or (row_start, row_end, col_start, \
                 col_end), got {other:?}"
            ))),
        };
    }
    let (r0, r1, c0, c1): (i64, i64, i64, i64) = window.extract().map_err(|_| {
        errors::value_error(
            "window must be \"official\", \"full\" or four integers (row_start, row_end, \
             col_start, col_end), half-open",
        )
    })?;
    if [r0, r1, c0, c1].iter().any(|&v| v < 0) || r0 > r1 || c0 > c1 {
        return Err(errors::value_error(format!(
            "window ({r0}, {r1}, {c0}, {c1}) must be non-negative with start <= end"
        )));
    }
    Ok(PdrWindow {
        rows: [r0 as usize, r1 as usize],
        cols: [c0 as usize, c1 as usize],
    })
}

/// The pseudo dense representation of a sparse LiDAR map in metres (`fusiondepth pdr`): float32
/// (2, H, W), channel 0 the expanded depth in metres/100, channel 1 the confidence.
#[pyfunction]
#[pyo3(signature = (lidar_m, mode="stencil", radius=2.0, window=None))]
pub(crate) fn pdr<'py>(
    py: Python<'py>,
    lidar_m: &Bound<'py, PyAny>,
    mode: &str,
    radius: f32,
    window: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray3<f32>>> {
    let lidar = arrays::depth_map(lidar_m, "lidar_m")?;
    let size = lidar.size();
    let mode = match mode {
        "stencil" => PdrMode::Stencil,
        "disc" => PdrMode::Disc { radius },
        _ => {
            return Err(errors::value_error(format!(
                "mode must be \"stencil\" or \"disc\", got {mode:?}"
            )))
        }
    };
    let window = match window {
        None => PdrWindow::official_for(size),
        Some(w) => pdr_window(w, size)?,
    };
    let mut builder = PdrBuilder::new(mode, window).map_err(errors::geom)?;
    let pdr = py
        .detach(|| -> Result<_, fd_geom::GeomError> {
            // The network channel is metres/100 as an f32 division, as the official generator
            // and `SparseDepth::to_depth_map_div100` compute it.
            let values = lidar.as_slice().iter().map(|&d| d / 100.0).collect();
            Ok(builder.build(&DepthMap::from_vec(size, values)?))
        })
        .map_err(errors::geom)?;
    let mut flat = pdr.depth_div100.into_vec();
    flat.extend(pdr.confidence.into_vec());
    let array = Array3::from_shape_vec((2, size.height, size.width), flat)
        .expect("two maps of the input's size");
    Ok(array.into_pyarray(py))
}
