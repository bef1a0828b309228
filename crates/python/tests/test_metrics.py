"""Metrics against the official evaluate_depth.py / evaluate_completion.py results."""

import numpy as np
import pytest

import fusiondepth as fd
from conftest import dense

EIGEN = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
COMPLETION = ("rmse_mm", "mae_mm", "irmse_per_km", "imae_per_km")
# Official metrics are numpy float32 reductions; ours match them to f32 rounding (the Rust parity
# test's tolerance).
REL_TOL = 1e-5


def eigen_inputs(reference):
    t = reference.tensors
    gt = dense(t["eigen.gt.idx"], t["eigen.gt.val_f32"], (375, 1242))
    disp = dense(t["eigen.gt.idx"], t["eigen.pred_disp_375x1242_at_gt"], (375, 1242), fill=1.0)
    return gt, (1.0 / disp).astype(np.float32)


@pytest.mark.parametrize(
    "case, scaling",
    [
        ("direct_375x1242_with_overrides_median_scaling_on", "median"),
        ("direct_375x1242_with_overrides_median_scaling_off", "none"),
    ],
)
def test_eigen_metrics_match_the_official_script(reference, case, scaling):
    gt, pred = eigen_inputs(reference)
    want = reference.results["eigen"][case]
    got = fd.eigen_metrics(gt, pred, scaling=scaling)
    assert list(got)[:7] == list(EIGEN)
    assert got["n_pixels"] == want["n"]
    assert got["ratio"] == (want["ratio"][0] if want["ratio"] else 1.0)
    for name, value in zip(EIGEN, want["metrics"]):
        if name.startswith("a"):
            assert got[name] == value, name
        else:
            assert got[name] == pytest.approx(value, rel=REL_TOL), name


def test_eigen_metrics_lidar_scaling_and_crops(reference):
    gt, pred = eigen_inputs(reference)
    # LiDAR scaling with the GT itself as the "LiDAR" is median scaling.
    assert fd.eigen_metrics(gt, pred, scaling="lidar", lidar_m=gt) == fd.eigen_metrics(gt, pred)
    with pytest.raises(ValueError, match='scaling="lidar" needs lidar_m'):
        fd.eigen_metrics(gt, pred, scaling="lidar")
    none = fd.eigen_metrics(gt, pred, crop="none")
    garg = fd.eigen_metrics(gt, pred)
    assert none["n_pixels"] > garg["n_pixels"] == reference.results["eigen"]["mask_count"]
    assert fd.eigen_metrics(gt, pred, crop="eigen")["n_pixels"] != garg["n_pixels"]
    perfect = fd.eigen_metrics(gt, gt.copy(), scaling="none")
    assert perfect["abs_rel"] == 0 and perfect["a1"] == 1 and perfect["ratio"] == 1
    with pytest.raises(ValueError, match='crop must be "garg", "eigen" or "none"'):
        fd.eigen_metrics(gt, pred, crop="kitti")
    with pytest.raises(ValueError, match='scaling must be "median", "none" or "lidar"'):
        fd.eigen_metrics(gt, pred, scaling="mean")
    with pytest.raises(ValueError, match="no valid pixels: no ground-truth depth"):
        fd.eigen_metrics(np.zeros_like(gt), pred)
    with pytest.raises(ValueError, match="size mismatch: prediction vs ground truth"):
        fd.eigen_metrics(gt, np.ascontiguousarray(pred[:-1]))
    with pytest.raises(ValueError, match="depth range must satisfy"):
        fd.eigen_metrics(gt, pred, min_depth=90.0)


@pytest.mark.parametrize("case, scaling", [("median_scaling_on", "median"), ("median_scaling_off", "none")])
def test_completion_metrics_match_the_official_script(reference, case, scaling):
    t = reference.tensors
    gt = dense(t["completion.gt.idx"], t["completion.gt.val_f32"], (352, 1216))
    pred = dense(t["completion.gt.idx"], t["completion.pred_depth_at_gt"], (352, 1216), fill=1.0)
    want = reference.results["completion"][case]
    got = fd.completion_metrics(gt, pred, scaling=scaling)
    assert list(got)[:4] == list(COMPLETION)
    assert got["n_pixels"] == want["n"]
    for name, value in zip(COMPLETION, want["metrics"]):
        assert got[name] == pytest.approx(value, rel=REL_TOL), name
    with pytest.raises(ValueError, match='completion evaluation supports scaling "median" or "none"'):
        fd.completion_metrics(gt, pred, scaling="lidar")
