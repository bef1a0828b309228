"""A drop-in for Pseudo-LiDAR++'s ``GDC()`` (``gdc/gdc.py`` of mileyan/Pseudo_Lidar_V2).

Change ``from gdc import GDC`` to ``from fusiondepth.compat.plpp import GDC``: the arguments and the
return value are the same, the correction runs in Rust (fd-gdc) with the GIL released.

What is the same: the region box, the pitch band ``consider_range`` (degrees), the anchor rule
(LiDAR pixels within 2 m of the prediction), k nearest neighbours in 3-D, reconstruction weights
from the predicted depths, CG on the normal equations from the prediction with SciPy's stopping
rule (``recon_tol``, at most 10 x the number of free points iterations), and the output assembly
(the prediction with free pixels replaced and every LiDAR pixel pasted; with ``subsample=True``,
-1 outside the voxel subsample). The voxel subsample draws its permutation from numpy's global
legacy RNG (``np.random``) exactly as the original does, so ``np.random.seed(s)`` before the call
gives the same mask.

What differs:

- ``method``: only ``"cg"`` is implemented (what Pseudo-LiDAR++'s ``main_batch.py`` and
  FusionDepth pass). The original's default, ``"gmres"``, raises ``ValueError``: pass
  ``method="cg"``.
- ``W_tol`` is accepted and has no effect: the weights are solved in closed form, where the
  ridge term cancels exactly.
- The maps are corrected as float32 (float64 inputs are rounded to float32 first); the result has
  the dtype of ``pred_depth``.
- Neighbourhoods whose k depths are all equal get uniform weights instead of failing the frame.
- Bad inputs (NaN, mismatched shapes, a singular calibration) raise ``ValueError``.
"""

from typing import Any, Sequence, Tuple

import numpy as np

from .. import _native

__all__ = ["GDC"]

# The region box of the correction (rectified camera frame, metres): 1 < z < 80,
# -40 <= x < 40, -1 <= y < 2.5, the same box fd-gdc applies.
_Z_RANGE_M = (1.0, 80.0)
_X_RANGE_M = (-40.0, 40.0)
_Y_RANGE_M = (-1.0, 2.5)
# The voxel subsample's cell size and its grid over the box (x, y, z cells).
_VOXEL_M = 0.1
_GRID_CELLS = (800, 35, 800)
_GRID_OFFSET = (400, 10, 0)

Camera = Tuple[float, float, float, float, float, float]


def _camera_of(calib: Any) -> Camera:
    """(f_u, f_v, c_u, c_v, b_x, b_y) of a Pseudo-LiDAR++ ``Calibration``-like object or of a
    (3, 4) rectified projection matrix."""
    names = ("f_u", "f_v", "c_u", "c_v", "b_x", "b_y")
    if all(hasattr(calib, n) for n in names):
        return tuple(float(getattr(calib, n)) for n in names)  # type: ignore[return-value]
    p = getattr(calib, "P", calib)
    if isinstance(p, np.ndarray) and p.shape == (3, 4):
        p = p.astype(np.float64)
        f_u, f_v = float(p[0, 0]), float(p[1, 1])
        if f_u == 0.0 or f_v == 0.0:
            raise ValueError(f"invalid GDC calibration: zero focal length (f_u = {f_u}, f_v = {f_v})")
        return (f_u, f_v, float(p[0, 2]), float(p[1, 2]), float(p[0, 3]) / -f_u, float(p[1, 3]) / -f_v)
    raise ValueError(
        "calib must have the attributes f_u, f_v, c_u, c_v, b_x, b_y (Pseudo-LiDAR++'s "
        f"Calibration), a (3, 4) attribute P, or be a (3, 4) projection matrix; got {type(calib).__name__}"
    )


def _depth_array(values: Any, name: str) -> np.ndarray:
    array = np.asarray(values)
    if array.ndim != 2:
        raise ValueError(f"{name} must be a 2-D depth map (H, W), got shape {array.shape}")
    if not np.issubdtype(array.dtype, np.floating):
        raise ValueError(f"{name} must hold floating-point depths, got dtype {array.dtype}")
    return array


def _voxel_subsample_mask(pred_depth: np.ndarray, camera: Camera) -> np.ndarray:
    """The (H, W) mask of one random pseudo-LiDAR point per 0.1 m voxel of the region box.

    Pixels are lifted with the prediction, visited in the order of ``np.random.permutation`` of
    all pixels (one draw from the global legacy RNG, as Pseudo-LiDAR++ makes it), and in each voxel
    the point visited last is kept."""
    f_u, f_v, c_u, c_v, b_x, b_y = camera
    height, width = pred_depth.shape
    rows, cols = np.indices((height, width))
    z = pred_depth.astype(np.float64).ravel()
    x = ((cols.ravel() - c_u) * z) / f_u + b_x
    y = ((rows.ravel() - c_v) * z) / f_v + b_y
    order = np.random.permutation(height * width)
    inside = (
        (z > _Z_RANGE_M[0]) & (z < _Z_RANGE_M[1])
        & (x >= _X_RANGE_M[0]) & (x < _X_RANGE_M[1])
        & (y >= _Y_RANGE_M[0]) & (y < _Y_RANGE_M[1])
    )
    order = order[inside[order]]
    cells = [
        (np.floor(axis[order] / _VOXEL_M).astype(np.int64) + offset) % count
        for axis, offset, count in zip((x, y, z), _GRID_OFFSET, _GRID_CELLS)
    ]
    voxel = (cells[1] * _GRID_CELLS[2] + cells[2]) * _GRID_CELLS[0] + cells[0]
    # np.unique keeps each voxel's first occurrence; on the reversed order that is the last visit.
    _, first_in_reversed = np.unique(voxel[::-1], return_index=True)
    mask = np.zeros(height * width, dtype=bool)
    mask[order[::-1][first_in_reversed]] = True
    return mask.reshape(height, width)


def GDC(
    pred_depth: np.ndarray,
    gt_depth: np.ndarray,
    calib: Any,
    k: int = 10,
    W_tol: float = 1e-5,
    recon_tol: float = 1e-4,
    verbose: bool = False,
    method: str = "gmres",
    consider_range: Sequence[float] = (-0.1, 3.0),
    subsample: bool = False,
) -> np.ndarray:
    """Returns the depth map after Graph-based Depth Correction (GDC), same size and dtype as
    ``pred_depth``.

    Parameters (as Pseudo-LiDAR++'s ``GDC``):
        pred_depth - predicted depth map (H, W), metres
        gt_depth - LiDAR depth map (H, W), metres; -1 (or any value <= 0) means no return
        calib - the camera: an object with ``f_u, f_v, c_u, c_v, b_x, b_y`` (Pseudo-LiDAR++'s
            ``Calibration``), or a (3, 4) rectified projection matrix of the map's image
        k - neighbours per point in the KNN graph
        W_tol - accepted for compatibility; no effect (closed-form weights)
        recon_tol - CG relative tolerance (SciPy's legacy ``tol``)
        verbose - print the point counts and how CG ended
        method - ``"cg"``; ``"gmres"`` is not implemented and raises ``ValueError``
        consider_range - pitch band (degrees) of the pseudo-LiDAR points that are corrected
        subsample - keep one random pseudo-LiDAR point per 0.1 m voxel (draws from ``np.random``)
    """
    if method != "cg":
        raise ValueError(
            f"GDC method {method!r} is not implemented by fusiondepth; pass method='cg' "
            "(what Pseudo-LiDAR++'s main_batch.py and FusionDepth use)"
        )
    pred = _depth_array(pred_depth, "pred_depth")
    gt = _depth_array(gt_depth, "gt_depth")
    if gt.shape != pred.shape:
        raise ValueError(f"gt_depth has shape {gt.shape}, but pred_depth has shape {pred.shape}")
    if not (isinstance(k, (int, np.integer)) and k >= 1):
        raise ValueError(f"k must be a positive integer, got {k!r}")
    if len(consider_range) != 2:
        raise ValueError(f"consider_range must be (low, high) in degrees, got {consider_range!r}")
    camera = _camera_of(calib)
    pred32 = np.ascontiguousarray(pred, dtype=np.float32)
    gt32 = np.ascontiguousarray(gt, dtype=np.float32)
    mask = _voxel_subsample_mask(pred, camera) if subsample else None
    corrected, info, free = _native._gdc_plpp(
        pred32,
        gt32,
        camera,
        int(k),
        float(W_tol),
        float(recon_tol),
        (float(consider_range[0]), float(consider_range[1])),
        mask,
    )
    if verbose:
        print(f"N_PL={info['n_free']} N_L={info['n_anchors']}")
        print(
            f"GDC: {info['status']}, {info['iterations']} CG iterations, "
            f"converged {info['converged']}, relative residual {info['relative_residual']:.3e}, "
            f"{info['time_s']:.3f} s"
        )
    if mask is None and pred.dtype == np.float32:
        return corrected
    # Assembled from the caller's arrays, so float64 inputs keep their values where GDC does
    # not change them.
    if mask is None:
        out = pred.copy()
    else:
        out = np.full_like(pred, -1)
        out[mask] = pred[mask]
    out[free] = corrected[free]
    lidar = gt > 0
    out[lidar] = gt[lidar]
    return out
