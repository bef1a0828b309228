"""Times `fusiondepth.compat.plpp.GDC` against Pseudo-LiDAR++'s own `GDC()` on the same 375x1242
frames, interleaved in one run (PL++, then ours, per frame), and prints per-frame times, the ratio
of the medians and the load average.

    PLPP_DIR=/path/to/Pseudo_Lidar_V2 python crates/python/bench/bench_plpp.py [--frames 5]

Needs a Pseudo-LiDAR++ checkout (`$PLPP_DIR/gdc/gdc.py`) and numpy, SciPy < 1.14 (PL++ passes
`tol=` to `scipy.sparse.linalg.cg`, which 1.14 removed) and pykdtree importable; otherwise it
prints why it skips and exits 0. Both run with FusionDepth's settings (k 10, recon_tol 5e-4,
CG, pitch band -0.1..4 degrees) on a synthetic street scene with 4 LiDAR beams.
"""

import argparse
import importlib.util
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

HEIGHT, WIDTH = 375, 1242
# KITTI 2011_09_26 P_rect_02.
P_RECT_02 = np.array(
    [[721.5377, 0.0, 609.5593, 44.85728], [0.0, 721.5377, 172.854, 0.2163791], [0.0, 0.0, 1.0, 0.002745884]]
)
# Elevations (degrees, up positive) of the 4 beams FusionDepth keeps.
BEAMS_DEG = (1.0, -1.0, -3.0, -4.67)
SETTINGS = dict(k=10, W_tol=3e-5, recon_tol=5e-4, method="cg", consider_range=(-0.1, 4.0))


class PinholeCalibration:
    """What PL++'s GDC reads from its `Calibration`: the pinhole parameters and the lift of
    (u, v, depth) rows to rectified-camera points."""

    def __init__(self, p):
        self.f_u, self.f_v = p[0, 0], p[1, 1]
        self.c_u, self.c_v = p[0, 2], p[1, 2]
        self.b_x, self.b_y = p[0, 3] / -self.f_u, p[1, 3] / -self.f_v

    def project_image_to_rect(self, uv_depth):
        points = np.empty((uv_depth.shape[0], 3))
        points[:, 0] = (uv_depth[:, 0] - self.c_u) * uv_depth[:, 2] / self.f_u + self.b_x
        points[:, 1] = (uv_depth[:, 1] - self.c_v) * uv_depth[:, 2] / self.f_v + self.b_y
        points[:, 2] = uv_depth[:, 2]
        return points


def synthetic_frame(seed):
    """Truth: a ground plane 1.65 m below the camera, box-shaped cars and buildings, a facade at
    70 m; prediction: truth times a smooth bias and 1 % noise; LiDAR: the truth along 4 beams."""
    calib = PinholeCalibration(P_RECT_02)
    rows, cols = np.indices((HEIGHT, WIDTH), dtype=np.float64)
    dx, dy = (cols - calib.c_u) / calib.f_u, (rows - calib.c_v) / calib.f_v
    depth = np.full((HEIGHT, WIDTH), 70.0)
    below = dy > 1e-6
    depth[below] = np.minimum(depth[below], 1.65 / dy[below])
    rng = np.random.default_rng(seed)
    for _ in range(12):
        x0, z0 = rng.uniform(-15, 15), rng.uniform(6, 60)
        half_w, height = rng.uniform(0.8, 4.0), rng.uniform(1.4, 8.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = dx * z0
            y_at = dy * z0
        front = (np.abs(x_at - x0) < half_w) & (y_at > 1.65 - height) & (y_at < 1.65)
        depth[front] = np.minimum(depth[front], z0)
    field = 1.06 * (1 + 0.05 * np.sin(2 * np.pi * (1.5 * cols / WIDTH + 0.2))) * (1 + 0.04 * (rows / HEIGHT - 0.5))
    pred = (depth * field * (1 + 0.01 * rng.standard_normal(depth.shape))).astype(np.float32)
    lidar = np.full((HEIGHT, WIDTH), -1.0, np.float32)
    for elevation in BEAMS_DEG:
        row = np.round(calib.c_v - calib.f_v * np.tan(np.radians(elevation)) * np.sqrt(1 + dx[0] ** 2)).astype(int)
        keep = (row >= 0) & (row < HEIGHT) & (np.arange(WIDTH) % 2 == 0)
        lidar[row[keep], np.arange(WIDTH)[keep]] = depth[row[keep], np.arange(WIDTH)[keep]]
    return pred, lidar, calib


def load_plpp(plpp_dir):
    path = Path(plpp_dir) / "gdc" / "gdc.py"
    if not path.is_file():
        return None, f"{path} not found"
    missing = [m for m in ("scipy", "pykdtree") if importlib.util.find_spec(m) is None]
    if missing:
        return None, f"{', '.join(missing)} not importable"
    import scipy

    if tuple(int(v) for v in scipy.__version__.split(".")[:2]) >= (1, 14):
        return None, f"SciPy {scipy.__version__} has no cg(tol=...), which PL++ passes; use SciPy < 1.14"
    spec = importlib.util.spec_from_file_location("plpp_gdc", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.GDC, None


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=5)
    args = parser.parse_args()
    plpp_dir = os.environ.get("PLPP_DIR")
    if not plpp_dir:
        print("SKIPPED: set PLPP_DIR to a Pseudo-LiDAR++ checkout (with gdc/gdc.py) to run this benchmark")
        return 0
    # Recorded before PL++'s gdc.py is loaded: it sets the BLAS thread variables on import.
    blas_env = {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OPENBLAS_CORETYPE", "RAYON_NUM_THREADS")}
    plpp_gdc, why = load_plpp(plpp_dir)
    if plpp_gdc is None:
        print(f"SKIPPED: {why}")
        return 0
    from fusiondepth.compat.plpp import GDC as fd_gdc

    print(f"{HEIGHT}x{WIDTH}, {args.frames} frames, settings {SETTINGS}")
    print(f"cores {os.cpu_count()}, numpy {np.__version__}, environment {blas_env}")
    print(f"load average before: {os.getloadavg()}")
    times = {"plpp": [], "fusiondepth": []}
    for i in range(args.frames):
        pred, lidar, calib = synthetic_frame(seed=i)
        t0 = time.perf_counter()
        theirs = plpp_gdc(pred, lidar, calib, **SETTINGS)
        t1 = time.perf_counter()
        ours = fd_gdc(pred, lidar, calib, **SETTINGS)
        t2 = time.perf_counter()
        times["plpp"].append(t1 - t0)
        times["fusiondepth"].append(t2 - t1)
        diff = np.abs(theirs.astype(np.float64) - ours)
        print(f"frame {i}: PL++ {t1 - t0:.3f} s, fusiondepth {t2 - t1:.3f} s, "
              f"max |diff| {diff.max():.4f} m, mean {diff.mean():.2e} m")
    median = {k: statistics.median(v) for k, v in times.items()}
    print(f"median PL++ {median['plpp']:.3f} s, fusiondepth {median['fusiondepth']:.3f} s, "
          f"ratio {median['plpp'] / median['fusiondepth']:.1f}x")
    print(f"load average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
