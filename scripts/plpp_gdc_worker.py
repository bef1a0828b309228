#!/usr/bin/env python3
"""Runs Pseudo-LiDAR++'s own GDC() on request, for fd-gdc's side-by-side benchmark.

Started by `cargo bench -p fd-gdc --bench plpp` with PLPP_DIR pointing at a checkout of
Pseudo-LiDAR++ (the folder that holds gdc/gdc.py). One JSON request per stdin line:
  {"pred": "<f32 H×W .npy>", "lidar": "<f32 H×W .npy, -1 = no return>", "out": "<.npy to write>",
   "calib": {"f_u": .., "f_v": .., "c_u": .., "c_v": .., "b_x": .., "b_y": ..},
   "gdc": {keyword arguments of GDC()}}
and one JSON answer per line: {"seconds": <time inside GDC() only>} or {"error": "..."}.
The inputs are loaded before the clock starts, so only the correction itself is timed, as on
our side. Prints {"ready": true} once PL++ is imported; exits at end of input.
"""

import json
import os
import sys
import time


class PinholeCalib:
    """The one method of PL++'s calibration object that GDC() calls, from the six numbers."""

    def __init__(self, f_u, f_v, c_u, c_v, b_x, b_y):
        self.f_u, self.f_v, self.c_u, self.c_v, self.b_x, self.b_y = f_u, f_v, c_u, c_v, b_x, b_y

    def project_image_to_rect(self, uv_depth):
        import numpy as np

        depth = uv_depth[:, 2]
        out = np.empty((uv_depth.shape[0], 3))
        out[:, 0] = (uv_depth[:, 0] - self.c_u) * depth / self.f_u + self.b_x
        out[:, 1] = (uv_depth[:, 1] - self.c_v) * depth / self.f_v + self.b_y
        out[:, 2] = depth
        return out


def main():
    plpp_dir = os.environ.get("PLPP_DIR")
    if not plpp_dir:
        print(json.dumps({"error": "PLPP_DIR is not set"}), flush=True)
        return 2
    gdc_dir = os.path.join(plpp_dir, "gdc")
    if not os.path.isfile(os.path.join(gdc_dir, "gdc.py")):
        print(json.dumps({"error": f"{gdc_dir}/gdc.py not found"}), flush=True)
        return 2
    # gdc.py sets the BLAS thread variables to 2 when imported; the benchmark's own settings
    # (already in the environment before numpy loads) must win, so import numpy first.
    try:
        import numpy as np

        sys.path.insert(0, gdc_dir)
        from gdc import GDC
    except Exception as e:  # missing numpy, scipy or pykdtree
        print(json.dumps({"error": f"cannot import PL++ GDC: {e}"}), flush=True)
        return 2
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        if not line.strip():
            continue
        try:
            req = json.loads(line)
            pred = np.load(req["pred"]).astype(np.float32)
            lidar = np.load(req["lidar"]).astype(np.float32)
            calib = PinholeCalib(**req["calib"])
            start = time.perf_counter()
            out = GDC(pred, lidar, calib, **req["gdc"])
            seconds = time.perf_counter() - start
            np.save(req["out"], out.astype(np.float32))
            print(json.dumps({"seconds": seconds}), flush=True)
        except Exception as e:
            print(json.dumps({"error": f"{type(e).__name__}: {e}"}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
