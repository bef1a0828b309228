"""KITTI readers and writers: calibration, velodyne scans, depth PNGs."""

import shutil
import warnings

import numpy as np
import pytest

import fusiondepth as fd


def _numbers(path, key):
    for line in path.read_text().splitlines():
        name, _, values = line.partition(":")
        if name.strip() == key:
            return np.array([float(v) for v in values.split()])
    raise KeyError(key)


def test_read_calib_gives_the_file_values(reference):
    calib = fd.read_calib(reference.root)
    cam_to_cam = reference.root / "calib_cam_to_cam.txt"
    velo_to_cam = reference.root / "calib_velo_to_cam.txt"
    assert calib.cameras == [2, 3]
    np.testing.assert_array_equal(calib.P_rect_02, _numbers(cam_to_cam, "P_rect_02").reshape(3, 4))
    np.testing.assert_array_equal(calib.P_rect_03, _numbers(cam_to_cam, "P_rect_03").reshape(3, 4))
    np.testing.assert_array_equal(calib.R_rect_00, _numbers(cam_to_cam, "R_rect_00").reshape(3, 3))
    rigid = calib.cam0_from_velo
    np.testing.assert_array_equal(rigid[:3, :3], _numbers(velo_to_cam, "R").reshape(3, 3))
    np.testing.assert_array_equal(rigid[:3, 3], _numbers(velo_to_cam, "T"))
    np.testing.assert_array_equal(rigid[3], [0, 0, 0, 1])
    assert calib.image_size(2) == (375, 1242)
    # P_rect · R_rect · [R|T], to rounding (the Rust parity test checks the bits).
    rect = np.eye(4)
    rect[:3, :3] = calib.R_rect_00
    for cam, p in ((2, calib.P_rect_02), (3, calib.P_rect_03)):
        np.testing.assert_allclose(calib.image_from_velo(cam), p @ rect @ rigid, rtol=1e-14, atol=1e-12)
    assert "cameras=[2, 3]" in repr(calib)


def test_read_calib_errors_name_the_file(reference, tmp_path):
    with pytest.raises(FileNotFoundError, match="calib_cam_to_cam.txt"):
        fd.read_calib(tmp_path)
    shutil.copy(reference.root / "calib_velo_to_cam.txt", tmp_path)
    (tmp_path / "calib_cam_to_cam.txt").write_text("P_rect_02: 1 2 3\nS_rect_02: 1242 375\nR_rect_00: 1 0 0 0 1 0 0 0 1\n")
    with pytest.raises(ValueError, match=r"calib_cam_to_cam.txt:1: key `P_rect_02` has 3 values, expected 12"):
        fd.read_calib(tmp_path)
    calib = fd.read_calib(reference.root)
    with pytest.raises(ValueError, match="P_rect_00"):
        calib.P_rect_00
    with pytest.raises(ValueError, match="cam must be a KITTI camera index"):
        calib.image_from_velo(5)


def test_read_velodyne_is_the_raw_file(reference):
    path = reference.root / "velo64_0000000000.bin"
    scan = fd.read_velodyne(path)
    raw = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    assert scan.dtype == np.float32 and scan.flags.c_contiguous
    assert np.array_equal(scan.view(np.uint32), raw.view(np.uint32))
    assert len(scan) == reference.results["sparsify"]["n_in"]


def test_read_velodyne_errors_and_dropped_points(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing velodyne scan"):
        fd.read_velodyne(tmp_path / "none.bin")
    truncated = tmp_path / "truncated.bin"
    truncated.write_bytes(b"\0" * 20)
    with pytest.raises(ValueError, match=r"truncated.bin: truncated scan: 20 bytes"):
        fd.read_velodyne(truncated)
    points = np.array([[1, 2, 3, 0.5], [np.nan, 0, 0, 0], [4, 5, 6, 0.25]], dtype=np.float32)
    with_nan = tmp_path / "nan.bin"
    points.tofile(with_nan)
    with pytest.warns(RuntimeWarning, match="dropped 1 points"):
        scan = fd.read_velodyne(with_nan)
    np.testing.assert_array_equal(scan, points[[0, 2]])


def test_write_velodyne_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    scan = rng.normal(size=(100, 4)).astype(np.float32)
    path = tmp_path / "scan.bin"
    fd.write_velodyne(path, scan)
    assert np.array_equal(np.fromfile(path, dtype="<f4").reshape(-1, 4), scan)
    assert [p.name for p in tmp_path.iterdir()] == ["scan.bin"]  # no temporary file left


def test_depth_png_round_trip(tmp_path):
    rng = np.random.default_rng(5)
    depth_m = rng.uniform(0.01, 90.0, size=(37, 53)).astype(np.float32)
    depth_m[::7, ::3] = 0.0
    path = tmp_path / "depth.png"
    fd.write_depth_png(path, depth_m)
    back = fd.read_depth_png(path)
    assert back.shape == depth_m.shape and back.dtype == np.float32
    # KITTI stores round(depth · 256): the read value is within half a step, 0 stays 0.
    assert np.all(np.abs(back - depth_m) <= 0.5 / 256 + 1e-6)
    assert np.array_equal(back == 0, depth_m == 0)
    assert np.array_equal(back * 256, np.round(back * 256))


def test_depth_png_clamps_and_invalidates_with_warnings(tmp_path):
    depth_m = np.array([[300.0, -2.0, 1.0]], dtype=np.float32)
    path = tmp_path / "d.png"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fd.write_depth_png(path, depth_m)
    messages = [str(w.message) for w in caught]
    assert any("1 pixels deeper than" in m for m in messages), messages
    assert any("1 negative pixels written as 0" in m for m in messages), messages
    np.testing.assert_array_equal(fd.read_depth_png(path), [[65535 / 256, 0.0, 1.0]])


def test_read_depth_png_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing depth PNG"):
        fd.read_depth_png(tmp_path / "none.png")
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png at all")
    with pytest.raises(ValueError, match="bad.png"):
        fd.read_depth_png(bad)
    # Missing folders are created; a file where a folder should be is an OSError naming it.
    fd.write_depth_png(tmp_path / "new_dir" / "d.png", np.ones((2, 2), np.float32))
    (tmp_path / "a_file").write_text("")
    with pytest.raises(OSError, match="a_file"):
        fd.write_depth_png(tmp_path / "a_file" / "d.png", np.ones((2, 2), np.float32))
