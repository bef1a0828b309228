"""Type stubs of the fusiondepth extension module (Rust, PyO3).

Maps are float32 (H, W) arrays in metres, 0 (or <= 0) = no value; scans are float32 (N, 4) arrays
(x, y, z, reflectance) in the velodyne frame (x forward, y left, z up, metres); sizes are (H, W);
matrices are float64. Array arguments must be C-contiguous, aligned, finite and of the stated
dtype, or ``ValueError`` names the argument and the problem.
"""

import os
from typing import Dict, List, Literal, Optional, Sequence, Tuple, Union, overload

import numpy as np
import numpy.typing as npt

PathLike = Union[str, "os.PathLike[str]"]
F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
Size = Tuple[int, int]

__version__: str

class Calibration:
    """The calibration of a KITTI raw date folder (``read_calib``)."""

    @property
    def P_rect_00(self) -> F64:
        """(3, 4) rectified projection of camera 0 (``ValueError`` when the file lacks it)."""
    @property
    def P_rect_01(self) -> F64:
        """(3, 4) rectified projection of camera 1."""
    @property
    def P_rect_02(self) -> F64:
        """(3, 4) rectified projection of the left colour camera (``image_02``)."""
    @property
    def P_rect_03(self) -> F64:
        """(3, 4) rectified projection of the right colour camera (``image_03``)."""
    @property
    def R_rect_00(self) -> F64:
        """(3, 3) rotation camera 0 → rectified camera 0."""
    @property
    def cam0_from_velo(self) -> F64:
        """(4, 4) rigid transform velodyne → camera 0 (``calib_velo_to_cam.txt``), metres."""
    @property
    def cameras(self) -> List[int]:
        """KITTI indices of the cameras the file describes."""
    def image_size(self, cam: int = 2) -> Size:
        """``S_rect_0X`` of camera ``cam`` as (H, W) pixels."""
    def image_from_velo(self, cam: int = 2) -> F64:
        """(3, 4) ``P_rect_0X · R_rect_00 · [R|T]``: velodyne points → homogeneous pixels."""

SampleKey = Union[str, Tuple[str, int], Tuple[str, int, int]]

class KittiTriplets:
    """FusionDepth stage-1 training samples from a KITTI raw folder and a monodepth2 split file,
    a map-style dataset (``fusiondepth.data.KittiTriplets``).

    Items are dicts with the official trainer's keys: ``("color", f, 0)`` and
    ``("color_aug", f, 0)`` (3, H, W) in [0, 1] for f in (-1, 0, 1); ``("color", 0, s)`` for
    s in 1..3; ``("2channel", f, 0)`` (2, H, W) PDRs and ``"2channel"`` (frame 0's);
    ``"4beam"`` (1, H, W) metres/100; ``("K", s)``, ``("inv_K", s)`` (4, 4) for s in 0..3;
    ``"index"``, ``"flipped"``, ``"jittered"``. All arrays float32. Flip and jitter are drawn
    from (seed, epoch, index)."""

    def __init__(
        self,
        root: PathLike,
        split: PathLike,
        size: Size = (192, 640),
        *,
        seed: int = 0,
        epoch: int = 0,
        image_ext: Optional[Literal["png", "jpg"]] = None,
        flip_prob: float = 0.5,
        jitter_prob: float = 0.5,
        cache_mib: int = 2048,
        beams: Union[None, str, Sequence[int]] = None,
        alignment: Literal["pad", "aligned"] = "pad",
    ) -> None:
        """``size`` is (H, W), multiples of 32; ``image_ext=None`` tries ``.jpg`` then ``.png``;
        ``beams`` are rows of the 64×1024 grid (default 2, 7, 12, 16) or a ``sparsify`` name;
        ``alignment`` as ``lidar_map``'s ("pad" needs twice ``size`` to hold the native image:
        at least 192×640 for KITTI). Bad settings raise ``ValueError``; a missing split file
        ``FileNotFoundError``."""
    def __len__(self) -> int: ...
    def __getitem__(self, index: int) -> Dict[SampleKey, Union[F32, int, bool]]:
        """Sample ``index`` (negative counts from the end; ``IndexError`` past the end). A
        missing file raises ``FileNotFoundError``, a malformed one ``ValueError``, naming it."""
    def set_epoch(self, epoch: int) -> None:
        """Sets the epoch the augmentation is drawn from (call it before each epoch)."""
    @property
    def epoch(self) -> int:
        """The epoch the augmentation is drawn from."""
    @property
    def seed(self) -> int:
        """The seed the augmentation is drawn from."""
    @property
    def size(self) -> Size:
        """The network input size (H, W)."""
    @property
    def cache_stats(self) -> Dict[str, float]:
        """The frame cache's ``hits``, ``misses``, ``frames``, ``bytes`` and ``hit_rate``."""

def read_calib(date_dir: PathLike) -> Calibration:
    """Reads ``calib_cam_to_cam.txt`` and ``calib_velo_to_cam.txt`` of a KITTI raw date folder.

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` (file and line named) for
    a malformed one."""

def read_velodyne(path: PathLike) -> F32:
    """A KITTI velodyne ``.bin`` as float32 (N, 4); non-finite points are dropped with a
    ``RuntimeWarning``."""

def write_velodyne(path: PathLike, scan: F32) -> None:
    """Writes a float32 (N, 4) scan as a KITTI ``.bin``, atomically (temporary file, then rename)."""

def read_depth_png(path: PathLike) -> F32:
    """A KITTI depth PNG (uint16, metres × 256) as float32 metres, 0 = no value."""

def write_depth_png(path: PathLike, depth_m: F32) -> None:
    """Writes float32 metres as a KITTI depth PNG, atomically; values above 255.996 m are
    clamped and negative ones stored as 0, each with a ``RuntimeWarning``."""

def sparsify(
    scan: F32,
    rows: Union[None, str, Sequence[int]] = None,
    *,
    random: Optional[int] = None,
    seed: int = 0,
) -> F32:
    """Keeps whole rows of the official 64×1024 angular grid (default rows 2, 7, 12, 16, the
    released FusionDepth 4-beam set; or a name: "fusiondepth", "paper", "one", "two", "three"),
    or with ``random=N`` about N points in the camera's view (seeded). Returns float32 (M, 4)."""

def project(
    scan: F32,
    calib: Union[Calibration, F64],
    cam: int = 2,
    size: Optional[Size] = None,
    depth: Literal["camera_z", "velo_x"] = "camera_z",
    pixel: Literal["devkit", "centered"] = "devkit",
    flip: bool = False,
) -> F32:
    """Projects a scan into camera ``cam``'s image (``size`` defaults to ``S_rect_0X``; required
    when ``calib`` is a (3, 4) ``image_from_velo`` matrix). Nearest point per pixel; float32
    (H, W) metres."""

def lidar_map(
    scan: F32,
    calib: Union[Calibration, F64],
    cam: int = 2,
    net_size: Size = (192, 640),
    alignment: Literal["pad", "aligned"] = "pad",
    depth: Literal["camera_z", "velo_x"] = "camera_z",
    pixel: Literal["devkit", "centered"] = "devkit",
    native_size: Optional[Size] = None,
    flip: bool = False,
) -> F32:
    """The sparse LiDAR map at network resolution, float32 (h, w) metres: "pad" pads the native
    map to twice ``net_size`` and 2×2 max-pools it (official), "aligned" projects with the
    image's resize scale."""

def pdr(
    lidar_m: F32,
    mode: Literal["stencil", "disc"] = "stencil",
    radius: float = 2.0,
    window: Union[None, Literal["official", "full"], Tuple[int, int, int, int]] = None,
) -> F32:
    """The pseudo dense representation of a LiDAR map in metres: float32 (2, H, W), channel 0
    the expanded depth in metres/100, channel 1 the confidence. ``window`` limits the centres
    (default "official": rows 76–189, columns 2–637 at 192×640, scaled to other sizes; or
    half-open (row_start, row_end, col_start, col_end))."""

@overload
def gdc(
    pred_m: F32,
    lidar_m: F32,
    P: F64,
    preset: Literal["beams", "random", "completion"] = "beams",
    solver: Optional[Literal["fast", "reference"]] = None,
    *,
    k: Optional[int] = None,
    recon_tol: Optional[float] = None,
    consider_range_deg: Optional[Tuple[float, float]] = None,
    max_iters: Optional[int] = None,
    return_info: Literal[False] = False,
) -> F32: ...
@overload
def gdc(
    pred_m: F32,
    lidar_m: F32,
    P: F64,
    preset: Literal["beams", "random", "completion"] = "beams",
    solver: Optional[Literal["fast", "reference"]] = None,
    *,
    k: Optional[int] = None,
    recon_tol: Optional[float] = None,
    consider_range_deg: Optional[Tuple[float, float]] = None,
    max_iters: Optional[int] = None,
    return_info: Literal[True],
) -> Tuple[F32, Dict[str, object]]:
    """Graph-based depth correction (Pseudo-LiDAR++) of a prediction with sparse LiDAR (<= 0 = no
    return), both float32 (H, W) metres; ``P`` is the (3, 4) rectified projection of that image
    (scaled or cropped like the maps). Presets: "beams" (FusionDepth, 4 beams), "random",
    "completion"; keywords override single parameters. ``solver=None`` uses fd-gdc's default,
    "fast"; "reference" is the plain CG loop (the same bits, slower). With ``return_info`` also
    a dict (status, iterations, converged, relative_residual, n_free, n_anchors, degenerate_rows,
    time_s)."""

def gdc_batch(
    preds_m: Sequence[F32],
    lidars_m: Sequence[F32],
    P: Union[F64, Sequence[F64]],
    preset: Literal["beams", "random", "completion"] = "beams",
    solver: Optional[Literal["fast", "reference"]] = None,
    *,
    k: Optional[int] = None,
    recon_tol: Optional[float] = None,
    consider_range_deg: Optional[Tuple[float, float]] = None,
    max_iters: Optional[int] = None,
) -> List[F32]:
    """``gdc`` over many frames on every core, results in input order (each the same as ``gdc``
    on it). ``P`` is one matrix or one per frame."""

def eigen_metrics(
    gt_m: F32,
    pred_m: F32,
    scaling: Literal["median", "none", "lidar"] = "median",
    crop: Literal["garg", "eigen", "none"] = "garg",
    lidar_m: Optional[F32] = None,
    min_depth: float = 1e-3,
    max_depth: float = 80.0,
) -> Dict[str, float]:
    """The Eigen metrics of one image (abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3) plus the
    scale ``ratio`` applied and ``n_pixels``; GT and prediction in metres, same size."""

def completion_metrics(
    gt_m: F32,
    pred_m: F32,
    scaling: Literal["median", "none"] = "median",
) -> Dict[str, float]:
    """KITTI depth-completion metrics of one image from metres: rmse_mm, mae_mm, irmse_per_km,
    imae_per_km, plus ``ratio`` and ``n_pixels``."""

def _gdc_plpp(
    pred_m: F32,
    lidar_m: F32,
    camera: Tuple[float, float, float, float, float, float],
    k: int,
    w_tol: float,
    recon_tol: float,
    consider_range_deg: Tuple[float, float],
    subsample_mask: Optional[npt.NDArray[np.bool_]] = None,
) -> Tuple[F32, Dict[str, object], npt.NDArray[np.bool_]]: ...
