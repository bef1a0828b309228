"""Every array argument of every function refuses a wrong dtype, shape, layout or NaN with a
ValueError naming the argument, and the interpreter survives."""

import numpy as np
import pytest

import fusiondepth as fd

H, W = 24, 40
P = np.array([[40.0, 0.0, 20.0, 0.0], [0.0, 40.0, 12.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
IMAGE_FROM_VELO = np.array([[0.0, -40.0, 20.0, 0.0], [0.0, 0.0, -40.0, 0.0], [1.0, 0.0, 0.0, 0.0]])


def depth():
    return np.full((H, W), 10.0, np.float32)


def scan():
    return np.array([[10.0, 0.5, -0.5, 0.2]] * 5, np.float32)


# (function, the keyword arguments of a valid call, the argument to spoil, what it holds)
CALLS = [
    (fd.gdc, {"pred_m": depth(), "lidar_m": depth(), "P": P}, "pred_m", "map"),
    (fd.gdc, {"pred_m": depth(), "lidar_m": depth(), "P": P}, "lidar_m", "map"),
    (fd.gdc, {"pred_m": depth(), "lidar_m": depth(), "P": P}, "P", "matrix"),
    (fd.gdc_batch, {"preds_m": [depth()], "lidars_m": [depth()], "P": P}, "preds_m", "map_list"),
    (fd.gdc_batch, {"preds_m": [depth()], "lidars_m": [depth()], "P": P}, "lidars_m", "map_list"),
    (fd.eigen_metrics, {"gt_m": depth(), "pred_m": depth()}, "gt_m", "map"),
    (fd.eigen_metrics, {"gt_m": depth(), "pred_m": depth()}, "pred_m", "map"),
    (fd.eigen_metrics, {"gt_m": depth(), "pred_m": depth(), "scaling": "lidar", "lidar_m": depth()}, "lidar_m", "map"),
    (fd.completion_metrics, {"gt_m": depth(), "pred_m": depth()}, "gt_m", "map"),
    (fd.completion_metrics, {"gt_m": depth(), "pred_m": depth()}, "pred_m", "map"),
    (fd.pdr, {"lidar_m": depth()}, "lidar_m", "map"),
    (fd.sparsify, {"scan": scan()}, "scan", "scan"),
    (fd.project, {"scan": scan(), "calib": IMAGE_FROM_VELO, "size": (H, W)}, "scan", "scan"),
    (fd.project, {"scan": scan(), "calib": IMAGE_FROM_VELO, "size": (H, W)}, "calib", "matrix"),
    (fd.lidar_map, {"scan": scan(), "calib": IMAGE_FROM_VELO, "native_size": (H, W), "net_size": (H, W), "alignment": "aligned"}, "scan", "scan"),
]


def spoiled(kind: str, good):
    """(description, bad value, expected message) for each way an argument can be wrong."""
    base = good[0] if kind == "map_list" else good
    nan = base.copy()
    nan.flat[5] = np.nan
    cases = [
        ("dtype", base.astype(np.float64 if base.dtype == np.float32 else np.float32), "must have dtype"),
        ("ndim", base[None], "-D array"),
        ("non-array", base.tolist(), "must be a" if kind == "matrix" else "must be a numpy array"),
        ("big-endian", base.astype(base.dtype.newbyteorder(">")), "must have dtype"),
    ]
    if kind != "matrix":
        wide = np.zeros((base.shape[0], base.shape[1] * 2), base.dtype)
        wide[:, ::2] = base
        cases.append(("strided", wide[:, ::2], "not C-contiguous"))
        cases.append(("fortran", np.asfortranarray(np.repeat(base, 2, axis=1)), "not C-contiguous"))
    else:
        cases.append(("shape", np.zeros((4, 4)), "must have shape"))
    if kind == "scan":
        cases.append(("columns", np.zeros((5, 3), np.float32), "must have shape (N, 4)"))
        # A scan of points that are all NaN has nothing left (a NaN point among others is
        # dropped with a warning: test_non_finite_scan_points_are_dropped_and_counted).
        cases.append(("all-nan", np.full((3, 4), np.nan, np.float32), "no finite point"))
    else:
        cases.append(("nan", nan, "non-finite"))
    if kind == "map_list":
        return [(d, [v], m) for d, v, m in cases]
    return cases


PARAMS = [
    pytest.param(fn, kwargs, arg, bad, message, id=f"{fn.__name__}-{arg}-{desc}")
    for fn, kwargs, arg, kind in CALLS
    for desc, bad, message in spoiled(kind, kwargs[arg])
]


@pytest.mark.parametrize("fn, kwargs, arg, bad, message", PARAMS)
def test_bad_array_raises_value_error(fn, kwargs, arg, bad, message):
    fn(**kwargs)  # the unspoiled call works
    spoiled_kwargs = dict(kwargs, **{arg: bad})
    # gdc_batch names the frame's map like gdc does, after the frame index.
    name = {"preds_m": "frame 0: pred_m", "lidars_m": "frame 0: lidar_m"}.get(arg, arg)
    with pytest.raises(ValueError) as caught:
        fn(**spoiled_kwargs)
    text = str(caught.value)
    assert message in text, text
    assert name in text, text


def test_empty_and_huge_sizes_are_refused_cleanly(tmp_path):
    with pytest.raises(ValueError, match="size must be"):
        fd.project(scan(), IMAGE_FROM_VELO, size=(1 << 20, 1 << 20))
    with pytest.raises(ValueError, match="size must be"):
        fd.project(scan(), IMAGE_FROM_VELO, size=(-1, 5))
    out = fd.gdc(np.zeros((0, 0), np.float32), np.zeros((0, 0), np.float32), P)
    assert out.shape == (0, 0)
    with pytest.raises(ValueError, match="cannot write a 0x0"):
        fd.write_depth_png(tmp_path / "never.png", np.zeros((0, 0), np.float32))


def test_read_only_arrays_are_accepted():
    pred = depth()
    pred.flags.writeable = False
    out = fd.gdc(pred, depth(), P)
    assert np.array_equal(out, fd.gdc(depth(), depth(), P))
    # The result is a fresh array the caller may change.
    assert out.flags.writeable and out.flags.c_contiguous


SCAN_CALLS = [(fn, kwargs) for fn, kwargs, arg, kind in CALLS if kind == "scan"]


@pytest.mark.parametrize("fn, kwargs", SCAN_CALLS, ids=[f[0].__name__ for f in SCAN_CALLS])
def test_non_finite_scan_points_are_dropped_and_counted(fn, kwargs):
    """The CLI's rule: a point with a NaN or infinite coordinate is dropped, and the count said."""
    good = kwargs["scan"]
    bad = np.concatenate([good, np.array([[np.nan, 0, 0, 0], [1, np.inf, 0, 0]], np.float32)])
    with pytest.warns(RuntimeWarning, match=f"scan: dropped 2 of {len(bad)} points with non-finite coordinates"):
        got = fn(**dict(kwargs, scan=bad))
    np.testing.assert_array_equal(got, fn(**kwargs))
