"""fusiondepth: FusionDepth's LiDAR preprocessing, graph-based depth correction (GDC) and depth
metrics on numpy arrays, implemented in Rust.

Conventions: maps are float32 ``(H, W)`` arrays in metres with 0 (or anything <= 0) meaning "no
value"; scans are float32 ``(N, 4)`` arrays (x, y, z, reflectance) in the velodyne frame;
sizes are ``(H, W)`` tuples as numpy orders them; matrices are float64. Array arguments must be
C-contiguous with finite values and the stated dtype, otherwise ``ValueError`` says which
argument is wrong and how. The work runs with the GIL released.

``fusiondepth.compat.plpp.GDC`` is a drop-in for Pseudo-LiDAR++'s ``gdc.GDC()``;
``fusiondepth.data.KittiTriplets`` gives the stage-1 training samples as a PyTorch-style dataset.
"""

from ._native import (
    Calibration,
    __version__,
    completion_metrics,
    eigen_metrics,
    gdc,
    gdc_batch,
    lidar_map,
    pdr,
    project,
    read_calib,
    read_depth_png,
    read_velodyne,
    sparsify,
    write_depth_png,
    write_velodyne,
)
from . import compat, data

__all__ = [
    "Calibration",
    "__version__",
    "compat",
    "completion_metrics",
    "data",
    "eigen_metrics",
    "gdc",
    "gdc_batch",
    "lidar_map",
    "pdr",
    "project",
    "read_calib",
    "read_depth_png",
    "read_velodyne",
    "sparsify",
    "write_depth_png",
    "write_velodyne",
]
