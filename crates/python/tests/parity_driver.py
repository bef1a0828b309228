"""Runs every fusiondepth function on the shared fixtures' inputs and writes the results for
`python_parity.rs`, which recomputes them with the Rust API and compares them bit for bit.

Usage: python parity_driver.py OUT_DIR REFERENCE_FIXTURES GDC_FIXTURES
"""

import json
import sys
from pathlib import Path

import numpy as np

import fusiondepth as fd
from fusiondepth.compat.plpp import GDC


def main(out: Path, reference: Path, gdc_dir: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    save = lambda name, array: np.save(out / f"{name}.npy", array)  # noqa: E731

    calib = fd.read_calib(reference)
    calib_json = {
        "P_rect_02": calib.P_rect_02.tolist(),
        "P_rect_03": calib.P_rect_03.tolist(),
        "R_rect_00": calib.R_rect_00.tolist(),
        "cam0_from_velo": calib.cam0_from_velo.tolist(),
        "image_from_velo_2": calib.image_from_velo(2).tolist(),
        "image_from_velo_3": calib.image_from_velo(3).tolist(),
        "image_size_2": list(calib.image_size(2)),
    }
    (out / "calib.json").write_text(json.dumps(calib_json))

    scan = fd.read_velodyne(reference / "velo64_0000000000.bin")
    save("velo64", scan)
    sparse = fd.sparsify(scan)
    save("sparsify_default", sparse)
    save("sparsify_paper", fd.sparsify(scan, rows="paper"))
    save("sparsify_rows_16_3", fd.sparsify(scan, rows=[16, 3]))
    save("sparsify_random_200_seed7", fd.sparsify(scan, random=200, seed=7))
    fd.write_velodyne(out / "sparse.bin", sparse)

    for depth in ("camera_z", "velo_x"):
        for pixel in ("devkit", "centered"):
            save(f"project_2_{depth}_{pixel}", fd.project(scan, calib, cam=2, depth=depth, pixel=pixel))
    save("project_3_flip", fd.project(scan, calib, cam=3, flip=True))
    save("project_matrix_200x600", fd.project(scan, calib.image_from_velo(2), size=(200, 600)))

    save("lidar_map_pad", fd.lidar_map(sparse, calib))
    save("lidar_map_pad_flip_velo_x", fd.lidar_map(sparse, calib, flip=True, depth="velo_x"))
    save("lidar_map_aligned_96x320", fd.lidar_map(sparse, calib, net_size=(96, 320), alignment="aligned"))
    lidar_map = fd.lidar_map(sparse, calib)
    save("pdr_stencil", fd.pdr(lidar_map))
    save("pdr_disc_2.5_full", fd.pdr(lidar_map, mode="disc", radius=2.5, window="full"))

    meta = json.loads((gdc_dir / "meta.json").read_text())
    gdc_results = {}
    for res in ("192x640", "352x1216"):
        pred = np.load(gdc_dir / f"pred_depth_{res}.npy")
        lidar = np.load(gdc_dir / f"lidar4_depth_{res}.npy")
        P = np.array(meta[res]["P"], dtype=np.float64)
        for preset in ("beams", "random", "completion"):
            depth, info = fd.gdc(pred, lidar, P, preset=preset, return_info=True)
            save(f"gdc_{preset}_{res}", depth)
            gdc_results[f"{preset}_{res}"] = info["iterations"]
        save(f"gdc_k6_tol1e-3_{res}", fd.gdc(pred, lidar, P, k=6, recon_tol=1e-3))
        save(f"plpp_fusiondepth_{res}", GDC(pred, lidar, P, W_tol=3e-5, recon_tol=5e-4, method="cg", consider_range=(-0.1, 4.0)))
        np.random.seed(0)
        save(f"plpp_batch_{res}", GDC(pred, lidar, P, recon_tol=5e-4, method="cg", subsample=True))
    preds = [np.load(gdc_dir / f"pred_depth_{res}.npy") for res in ("192x640", "352x1216")]
    lidars = [np.load(gdc_dir / f"lidar4_depth_{res}.npy") for res in ("192x640", "352x1216")]
    Ps = [np.array(meta[res]["P"]) for res in ("192x640", "352x1216")]
    for i, depth in enumerate(fd.gdc_batch(preds, lidars, Ps, preset="random")):
        save(f"gdc_batch_random_{i}", depth)
    (out / "gdc_iterations.json").write_text(json.dumps(gdc_results))

    # Metrics on the synthetic 352x1216 frame: its true depth as GT, the prediction, the LiDAR.
    gt = np.load(gdc_dir / "true_depth_352x1216.npy")
    pred = np.load(gdc_dir / "pred_depth_352x1216.npy")
    lidar = np.maximum(np.load(gdc_dir / "lidar4_depth_352x1216.npy"), 0).astype(np.float32)
    metrics = {}
    for scaling in ("median", "none", "lidar"):
        for crop in ("garg", "eigen", "none"):
            metrics[f"eigen_{scaling}_{crop}"] = fd.eigen_metrics(gt, pred, scaling=scaling, crop=crop, lidar_m=lidar)
    metrics["eigen_median_garg_range_5_50"] = fd.eigen_metrics(gt, pred, min_depth=5.0, max_depth=50.0)
    for scaling in ("median", "none"):
        metrics[f"completion_{scaling}"] = fd.completion_metrics(gt, pred, scaling=scaling)
    (out / "metrics.json").write_text(json.dumps(metrics))

    fd.write_depth_png(out / "pred_352x1216.png", pred)
    save("pred_352x1216_png_read", fd.read_depth_png(out / "pred_352x1216.png"))


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3]))
