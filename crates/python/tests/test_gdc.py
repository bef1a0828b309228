"""GDC: the Pseudo-LiDAR++ drop-in against the official outputs, and the fusiondepth API."""

import numpy as np
import pytest

import fusiondepth as fd
from conftest import PlppCalibration
from fusiondepth.compat.plpp import GDC, _voxel_subsample_mask

RESOLUTIONS = ("192x640", "352x1216")
# Iterations the fixture README quotes for the official runs (FusionDepth and PL++ batch settings).
OFFICIAL_ITERS = {"192x640": 70, "352x1216": 122}
PLPP_ITERS = {"192x640": 65, "352x1216": 96}


def inputs(fx, res):
    return fx.npy("pred_depth", res), fx.npy("lidar4_depth", res)


def within_blas_noise(ours, official):
    # The fixture README's bounds: what two SciPy BLAS configurations show between themselves.
    diff = np.abs(ours.astype(np.float64) - official.astype(np.float64))
    assert diff.max() <= 0.15, diff.max()
    assert diff.mean() <= 0.01, diff.mean()


@pytest.mark.parametrize("res", RESOLUTIONS)
def test_plpp_gdc_matches_the_official_fusiondepth_run(gdc_fixtures, res):
    pred, lidar = inputs(gdc_fixtures, res)
    calib = PlppCalibration(gdc_fixtures.meta[res])
    ours = GDC(pred, lidar, calib, k=10, W_tol=3e-5, recon_tol=5e-4, method="cg", consider_range=(-0.1, 4.0))
    assert ours.shape == pred.shape and ours.dtype == pred.dtype
    within_blas_noise(ours, gdc_fixtures.npy("gdc_out_fusiondepth", res))
    # The same computation as fusiondepth.gdc with FusionDepth's beam preset, bit for bit.
    native, info = fd.gdc(pred, np.maximum(lidar, 0), gdc_fixtures.P(res), preset="beams", return_info=True)
    assert np.array_equal(ours.view(np.uint32), native.view(np.uint32))
    assert info["status"] == "corrected" and info["converged"]
    assert abs(info["iterations"] - OFFICIAL_ITERS[res]) <= 3


def test_plpp_gdc_fixed_iterations_match_tightly(gdc_fixtures):
    pred, lidar = inputs(gdc_fixtures, "192x640")
    out = fd.gdc(pred, lidar, gdc_fixtures.P("192x640"), recon_tol=0.0, max_iters=30)
    official = gdc_fixtures.npy("gdc_out_fusiondepth_fixed30iters", "192x640")
    assert np.abs(out.astype(np.float64) - official).max() <= 1e-4


@pytest.mark.parametrize("res", RESOLUTIONS)
def test_plpp_batch_subsample_reproduces_the_official_mask_and_output(gdc_fixtures, res):
    pred, lidar = inputs(gdc_fixtures, res)
    calib = PlppCalibration(gdc_fixtures.meta[res])
    official_mask = gdc_fixtures.npy("subsample_mask_plpp_batch", res)
    np.random.seed(0)
    camera = (calib.f_u, calib.f_v, calib.c_u, calib.c_v, calib.b_x, calib.b_y)
    assert np.array_equal(_voxel_subsample_mask(pred, camera), official_mask)
    np.random.seed(0)
    ours = GDC(pred, lidar, calib, W_tol=1e-5, recon_tol=5e-4, method="cg", subsample=True)
    official = gdc_fixtures.npy("gdc_out_plpp_batch", res)
    assert np.array_equal(ours == -1, official == -1)
    within_blas_noise(ours, official)


def test_plpp_gdc_keeps_the_callers_dtype_and_accepts_a_matrix(gdc_fixtures):
    pred, lidar = inputs(gdc_fixtures, "192x640")
    P = gdc_fixtures.P("192x640")
    as_float32 = GDC(pred, lidar, P, recon_tol=5e-4, method="cg")
    as_float64 = GDC(pred.astype(np.float64), lidar.astype(np.float64), P, recon_tol=5e-4, method="cg")
    assert as_float64.dtype == np.float64
    np.testing.assert_array_equal(as_float64, as_float32.astype(np.float64))
    # A non-contiguous view is fine here (it is converted, like numpy code would).
    transposed_twice = np.asfortranarray(pred)
    assert np.array_equal(GDC(transposed_twice, lidar, P, recon_tol=5e-4, method="cg"), as_float32)


def test_plpp_gdc_refuses_what_it_cannot_do(gdc_fixtures):
    pred, lidar = inputs(gdc_fixtures, "192x640")
    calib = PlppCalibration(gdc_fixtures.meta["192x640"])
    with pytest.raises(ValueError, match="method 'gmres' is not implemented"):
        GDC(pred, lidar, calib)
    with pytest.raises(ValueError, match="gt_depth has shape"):
        GDC(pred, lidar[:-1], calib, method="cg")
    with pytest.raises(ValueError, match="calib must have the attributes"):
        GDC(pred, lidar, "calib.txt", method="cg")
    bad = pred.copy()
    bad[10, 20] = np.nan
    with pytest.raises(ValueError, match=r"pred_depth holds a non-finite value \(NaN\) at row 10, column 20"):
        GDC(bad, lidar, calib, method="cg")
    with pytest.raises(ValueError, match="invalid GDC parameter: k must be at least 1"):
        fd.gdc(pred, lidar, calib.P, k=0)


def test_gdc_pastes_the_lidar_and_moves_towards_it(gdc_fixtures):
    pred, lidar = inputs(gdc_fixtures, "192x640")
    truth = gdc_fixtures.npy("true_depth", "192x640")
    out, info = fd.gdc(pred, lidar, gdc_fixtures.P("192x640"), return_info=True)
    has_lidar = lidar > 0
    assert np.array_equal(out[has_lidar], lidar[has_lidar])
    changed = (out != pred) & ~has_lidar
    assert changed.sum() <= info["n_free"] and changed.sum() > 0.5 * info["n_free"]
    err_before = np.abs(pred[changed] - truth[changed]).mean()
    err_after = np.abs(out[changed] - truth[changed]).mean()
    assert err_after < 0.8 * err_before, (err_before, err_after)


def test_gdc_presets_and_solver(gdc_fixtures):
    pred, lidar = inputs(gdc_fixtures, "192x640")
    P = gdc_fixtures.P("192x640")
    beams = fd.gdc(pred, lidar, P)
    assert np.array_equal(beams, fd.gdc(pred, lidar, P, solver="reference"))
    assert np.array_equal(beams, fd.gdc(pred, lidar, P, solver="fast"))
    assert np.array_equal(beams, fd.gdc(pred, lidar, P, consider_range_deg=(-0.1, 4.0)))
    wider = fd.gdc(pred, lidar, P, preset="random")
    assert np.array_equal(wider, fd.gdc(pred, lidar, P, consider_range_deg=(-1.5, 9.0)))
    assert not np.array_equal(beams, wider)
    completion = fd.gdc(pred, lidar, P, preset="completion")
    assert np.array_equal(completion, fd.gdc(pred, lidar, P, consider_range_deg=(-3.0, 9.0)))
    with pytest.raises(ValueError, match='solver must be "fast" or "reference"'):
        fd.gdc(pred, lidar, P, solver="magic")
    with pytest.raises(ValueError, match='preset must be "beams", "random" or "completion"'):
        fd.gdc(pred, lidar, P, preset="plpp")
    with pytest.raises(ValueError, match="the LiDAR depth map is 640x191"):
        fd.gdc(pred, np.ascontiguousarray(lidar[:-1]), P)
    with pytest.raises(ValueError, match=r"P must have shape \(3, 4\)"):
        fd.gdc(pred, lidar, np.eye(3))
    with pytest.raises(ValueError, match="zero focal length"):
        fd.gdc(pred, lidar, np.zeros((3, 4)))


def test_gdc_batch_equals_frame_by_frame(gdc_fixtures):
    frames = [inputs(gdc_fixtures, res) for res in RESOLUTIONS] + [inputs(gdc_fixtures, "192x640")]
    Ps = [gdc_fixtures.P(res) for res in RESOLUTIONS] + [gdc_fixtures.P("192x640")]
    batch = fd.gdc_batch([f[0] for f in frames], [f[1] for f in frames], Ps)
    assert len(batch) == 3
    for (pred, lidar), P, out in zip(frames, Ps, batch):
        assert np.array_equal(out.view(np.uint32), fd.gdc(pred, lidar, P).view(np.uint32))
    one_P = fd.gdc_batch([frames[0][0]] * 2, [frames[0][1]] * 2, Ps[0])
    assert all(np.array_equal(o, batch[0]) for o in one_P)
    assert fd.gdc_batch([], [], Ps[0]) == []
    with pytest.raises(ValueError, match="preds_m has 2 frames but lidars_m has 1"):
        fd.gdc_batch([frames[0][0]] * 2, [frames[0][1]], Ps[0])
    with pytest.raises(ValueError, match="P has 3 matrices for 1 frames"):
        fd.gdc_batch([frames[0][0]], [frames[0][1]], Ps)
    bad = frames[0][0].copy()
    bad[0, 0] = np.inf
    with pytest.raises(ValueError, match=r"frame 1: pred_m holds a non-finite value \(inf\)"):
        fd.gdc_batch([frames[0][0], bad], [frames[0][1]] * 2, Ps[0])


def test_gdc_without_anchors_returns_the_prediction():
    pred = np.full((20, 30), 10.0, np.float32)
    lidar = np.zeros_like(pred)
    P = np.array([[30.0, 0, 15, 0], [0, 30.0, 10, 0], [0, 0, 1, 0]])
    out, info = fd.gdc(pred, lidar, P, return_info=True)
    assert info["status"] == "no_anchors" and info["iterations"] == 0
    assert np.array_equal(out, pred)


def test_gdc_releases_the_gil(gdc_fixtures):
    import threading
    import time

    pred, lidar = inputs(gdc_fixtures, "352x1216")
    P = gdc_fixtures.P("352x1216")
    done = threading.Event()
    elapsed = []

    def work():
        t0 = time.perf_counter()
        fd.gdc(pred, lidar, P)
        elapsed.append(time.perf_counter() - t0)
        done.set()

    worker = threading.Thread(target=work)
    stamps = [time.perf_counter()]
    worker.start()
    while not done.is_set():
        stamps.append(time.perf_counter())
    worker.join()
    # Python kept running beside the correction: no pause of the main thread came near the
    # call's length, as one would if the GIL were held through it.
    longest_pause = max(np.diff(stamps))
    assert longest_pause < 0.5 * elapsed[0], (longest_pause, elapsed[0])
