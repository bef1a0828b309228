"""LiDAR preprocessing against the official FusionDepth / monodepth2 outputs (bit for bit)."""

import numpy as np
import pytest

import fusiondepth as fd
from conftest import dense

NATIVE_HW = (375, 1242)


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32).view(np.uint32)


@pytest.fixture(scope="module")
def scans(reference):
    return (
        fd.read_velodyne(reference.root / "velo64_0000000000.bin"),
        fd.read_velodyne(reference.root / "velo4beam_0000000000.bin"),
    )


def test_sparsify_is_the_official_4beam_scan(reference, scans):
    dense_scan, official = scans
    ours = fd.sparsify(dense_scan)
    assert np.array_equal(bits(ours), bits(official))
    assert np.array_equal(bits(fd.sparsify(dense_scan, rows=(2, 7, 12, 16))), bits(official))
    assert np.array_equal(bits(fd.sparsify(dense_scan, rows="fusiondepth")), bits(official))
    assert len(ours) == reference.results["sparsify"]["n_out"]


def test_sparsify_row_sets_and_order(scans):
    dense_scan, _ = scans
    per_row = {r: fd.sparsify(dense_scan, rows=[r]) for r in (2, 7, 12, 16)}
    # Rows come out in the order given, each row's points together.
    stacked = np.concatenate([per_row[r] for r in (16, 2, 12, 7)])
    assert np.array_equal(bits(fd.sparsify(dense_scan, rows=[16, 2, 12, 7])), bits(stacked))
    assert np.array_equal(bits(fd.sparsify(dense_scan, rows="paper")), bits(fd.sparsify(dense_scan, rows=[5, 7, 9, 11])))


def test_sparsify_random_is_seeded(scans):
    dense_scan, _ = scans
    a = fd.sparsify(dense_scan, random=200, seed=1)
    assert np.array_equal(a, fd.sparsify(dense_scan, random=200, seed=1))
    b = fd.sparsify(dense_scan, random=200, seed=2)
    assert not np.array_equal(a, b)
    # Each non-empty cell is kept with probability 1.8·200 / #non-empty: about 360 points.
    assert 250 < len(a) < 470, len(a)
    # Every kept point is a point of the scan.
    scan_rows = {tuple(p) for p in dense_scan.view(np.uint32)}
    assert all(tuple(p) in scan_rows for p in a.view(np.uint32))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"rows": [64]}, "beam row 64 is outside the 64-row angular grid"),
        ({"rows": [2, 2]}, "row 2 is listed twice"),
        ({"rows": []}, "the row list is empty"),
        ({"rows": [-1]}, "non-negative"),
        ({"rows": "seven"}, "unknown beam set"),
        ({"rows": 3.5}, "sequence of grid row indices"),
        ({"random": 0}, "random must be at least 1"),
        ({"rows": [2], "random": 10}, "either rows or random"),
    ],
)
def test_sparsify_bad_selections(scans, kwargs, message):
    with pytest.raises(ValueError, match=message):
        fd.sparsify(scans[0], **kwargs)


def test_project_matches_generate_depth_map(reference, scans):
    calib = fd.read_calib(reference.root)
    t = reference.tensors
    idx = t["md2_depth.cam2.idx"]
    for depth, key in (("camera_z", "vel_depth_false"), ("velo_x", "vel_depth_true")):
        ours = fd.project(scans[0], calib, cam=2, depth=depth)
        assert ours.shape == NATIVE_HW and ours.dtype == np.float32
        want = dense(idx, t[f"md2_depth.cam2.{key}.val_f64"], NATIVE_HW)
        assert np.array_equal(bits(ours), bits(want)), depth
    ours3 = fd.project(scans[0], calib, cam=3)
    want3 = dense(t["md2_depth.cam3.vel_depth_false.idx"], t["md2_depth.cam3.vel_depth_false.val_f64"], NATIVE_HW)
    assert np.array_equal(bits(ours3), bits(want3))
    assert np.count_nonzero(ours3) == reference.results["generate_depth_map"]["nnz_cam3"]


def test_project_options(reference, scans):
    calib = fd.read_calib(reference.root)
    devkit = fd.project(scans[0], calib)
    centered = fd.project(scans[0], calib, pixel="centered")
    # The devkit rule is round − 1: the same points one row and one column up-left.
    inner = devkit[:-1, :-1]
    assert np.array_equal(inner[inner > 0], centered[1:, 1:][inner > 0])
    assert np.array_equal(fd.project(scans[0], calib, flip=True), devkit[:, ::-1])
    # A matrix works as well as a Calibration, with the size given.
    matrix = fd.project(scans[0], calib.image_from_velo(2), size=NATIVE_HW)
    assert np.array_equal(matrix, devkit)
    with pytest.raises(ValueError, match="size is required"):
        fd.project(scans[0], calib.image_from_velo(2))
    with pytest.raises(ValueError, match='depth must be "camera_z" or "velo_x"'):
        fd.project(scans[0], calib, depth="z")
    with pytest.raises(ValueError, match='pixel must be "devkit" or "centered"'):
        fd.project(scans[0], calib, pixel="middle")
    with pytest.raises(ValueError, match="calib must be a fusiondepth.Calibration"):
        fd.project(scans[0], "calib.txt")


def test_lidar_map_pad_is_the_official_4beam_map(reference, scans):
    calib = fd.read_calib(reference.root)
    t = reference.tensors
    ours = fd.lidar_map(scans[1], calib)
    want = dense(t["fd_4beam.pooled_192x640.idx"], t["fd_4beam.pooled_192x640.val_f64"], (192, 640))
    assert ours.shape == (192, 640)
    assert np.array_equal(bits(ours), bits(want))
    assert np.array_equal(fd.lidar_map(scans[1], calib, flip=True), ours[:, ::-1])


def test_lidar_map_aligned_projects_at_network_scale(reference, scans):
    calib = fd.read_calib(reference.root)
    aligned = fd.lidar_map(scans[1], calib, alignment="aligned")
    assert aligned.shape == (192, 640)
    # Same points as the native projection, stretched by 640/1242 and 192/375: the depths kept
    # are the native ones (nearest per pixel), and nearly every native pixel survives.
    native = fd.project(scans[1], calib)
    assert set(np.unique(aligned[aligned > 0])) <= set(np.unique(native[native > 0]))
    assert np.count_nonzero(aligned) > 0.9 * np.count_nonzero(native)
    with pytest.raises(ValueError, match="network size for the padded LiDAR map"):
        fd.lidar_map(scans[1], calib, net_size=(96, 320))
    small = fd.lidar_map(scans[1], calib, net_size=(96, 320), alignment="aligned")
    assert small.shape == (96, 320)
    with pytest.raises(ValueError, match='alignment must be "pad" or "aligned"'):
        fd.lidar_map(scans[1], calib, alignment="stretch")
    with pytest.raises(ValueError, match="net_size must be"):
        fd.lidar_map(scans[1], calib, net_size=(0, 640))


def test_pdr_is_the_official_2channel(reference, scans):
    calib = fd.read_calib(reference.root)
    t = reference.tensors
    for flip in (False, True):
        prefix = f"pdr_192x640.flip_{flip}"
        ours = fd.pdr(fd.lidar_map(scans[1], calib, flip=flip))
        assert ours.shape == (2, 192, 640) and ours.dtype == np.float32
        for channel, name in enumerate(("depth_div100", "confidence")):
            want = dense(t[f"{prefix}.idx"], t[f"{prefix}.{name}"], (192, 640))
            assert np.array_equal(bits(ours[channel]), bits(want)), (flip, name)


def test_pdr_modes_and_windows():
    lidar_m = np.zeros((9, 9), np.float32)
    lidar_m[4, 4] = 10.0
    full = fd.pdr(lidar_m, window="full")
    conf = full[1]
    # The official stencil: centre 1, (±1, 0) 1/2, (±2, 0) and the diagonals 1/3, no row neighbours.
    assert conf[4, 4] == 1 and conf[3, 4] == conf[5, 4] == 0.5
    assert conf[2, 4] == conf[3, 3] == conf[5, 5] == np.float32(1 / 3)
    assert conf[4, 3] == conf[4, 5] == 0
    assert np.count_nonzero(conf) == 9
    assert np.all(full[0][conf > 0] == np.float32(10.0) / np.float32(100.0))
    # The default (official) window of a 9x9 map starts at row 9·76/192 = 3 and ends at 7.
    assert np.array_equal(fd.pdr(lidar_m), full)
    assert not np.any(fd.pdr(lidar_m, window=(0, 4, 0, 9)))
    disc = fd.pdr(lidar_m, mode="disc", radius=1.5, window="full")
    assert np.count_nonzero(disc[1]) == 9 and disc[1][4, 5] == 0.5
    with pytest.raises(ValueError, match="PDR disc radius must be in"):
        fd.pdr(lidar_m, mode="disc", radius=100.0)
    with pytest.raises(ValueError, match='mode must be "stencil" or "disc"'):
        fd.pdr(lidar_m, mode="square")
    with pytest.raises(ValueError, match="start <= end"):
        fd.pdr(lidar_m, window=(5, 2, 0, 9))
