"""fusiondepth.data.KittiTriplets on a small KITTI raw drive written here: the reference
fixture's calibration and 64-beam scan, and synthetic 1242x375 PNGs."""

import pickle
import shutil
import struct
import zlib
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from fusiondepth.data import KittiTriplets

DATE = "2011_09_26"
DRIVE = f"{DATE}_drive_0001_sync"
FRAMES = 5  # frames 0..4; samples are the middle three
H, W = 192, 640


def write_png(path, rgb):
    """An 8-bit RGB PNG (filter 0 on every row), so the test needs neither PIL nor the package's
    depth writer."""
    h, w, _ = rgb.shape
    rows = np.concatenate([np.zeros((h, 1), np.uint8), rgb.reshape(h, 3 * w)], axis=1)

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows.tobytes(), 1)) + chunk(b"IEND", b"")
    )


def frame_image(i):
    """A smooth colourful image that moves with the frame (un-symmetric, so flips show)."""
    y, x = np.mgrid[0:375, 0:1242].astype(np.float32)
    r = 40 + 180 * x / 1242
    g = 30 + 160 * (y / 375) ** 2
    b = 128 + 100 * np.sin((x + 9 * i) / 37.0) * np.cos(y / 23.0)
    return np.clip(np.stack([r, g, b], axis=-1), 0, 255).astype(np.uint8)


def make_drive(root, reference, frames=FRAMES):
    date_dir = root / DATE
    images = date_dir / DRIVE / "image_02" / "data"
    scans = date_dir / DRIVE / "velodyne_points" / "data"
    images.mkdir(parents=True)
    scans.mkdir(parents=True)
    for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt"):
        shutil.copy(reference.root / name, date_dir / name)
    scan = np.fromfile(reference.root / "velo64_0000000000.bin", dtype="<f4").reshape(-1, 4)
    for i in frames if not isinstance(frames, int) else range(frames):
        write_png(images / f"{i:010d}.png", frame_image(i))
        # Each frame's scan a little further away, so the frames' LiDAR maps differ.
        moved = scan.copy()
        moved[:, :3] *= 1 + 0.02 * i
        moved.tofile(scans / f"{i:010d}.bin")
    return images


def write_split(path, frames):
    path.write_text("".join(f"{DATE}/{DRIVE} {f} l\n" for f in frames))
    return path


@pytest.fixture(scope="module")
def drive(tmp_path_factory, reference):
    root = tmp_path_factory.mktemp("kitti")
    make_drive(root, reference)
    return root, write_split(root / "train_files.txt", [1, 2, 3])


def test_keys_shapes_and_dtypes(drive):
    ds = KittiTriplets(*drive)
    assert len(ds) == 3 and ds.size == (H, W) and ds.seed == 0 and ds.epoch == 0
    s = ds[0]
    expected = (
        {("color", f, 0) for f in (-1, 0, 1)}
        | {("color_aug", f, 0) for f in (-1, 0, 1)}
        | {("color", 0, s) for s in (1, 2, 3)}
        | {("2channel", f, 0) for f in (-1, 0, 1)}
        | {("K", s) for s in range(4)}
        | {("inv_K", s) for s in range(4)}
        | {"2channel", "4beam", "index", "flipped", "jittered"}
    )
    assert set(s) == expected
    for f in (-1, 0, 1):
        for key in (("color", f, 0), ("color_aug", f, 0)):
            a = s[key]
            assert a.shape == (3, H, W) and a.dtype == np.float32 and a.flags.c_contiguous, key
            assert a.min() >= 0.0 and a.max() <= 1.0, key
        assert s[("2channel", f, 0)].shape == (2, H, W) and s[("2channel", f, 0)].dtype == np.float32
    for scale in (1, 2, 3):
        level = s[("color", 0, scale)]
        assert level.shape == (3, H >> scale, W >> scale) and level.dtype == np.float32
        assert level.min() >= 0.0 and level.max() <= 1.0
        # Each level is a resize of the one above: the same picture, the same mean colour.
        np.testing.assert_allclose(level.mean(axis=(1, 2)), s[("color", 0, 0)].mean(axis=(1, 2)), atol=0.01)
    assert s["4beam"].shape == (1, H, W) and s["4beam"].dtype == np.float32
    assert s["2channel"] is s[("2channel", 0, 0)]
    for scale in range(4):
        assert s[("K", scale)].shape == (4, 4) and s[("K", scale)].dtype == np.float32
    assert s["index"] == 0 and isinstance(s["flipped"], bool) and isinstance(s["jittered"], bool)
    # Each frame shows its own image: the neighbours differ from frame 0.
    assert not np.array_equal(s[("color", -1, 0)], s[("color", 0, 0)])
    assert not np.array_equal(s[("color", 1, 0)], s[("color", 0, 0)])


def test_color_is_the_unjittered_input_and_flips_mirror_it(drive):
    plain = KittiTriplets(*drive, flip_prob=0.0, jitter_prob=0.0)
    jittered = KittiTriplets(*drive, flip_prob=0.0, jitter_prob=1.0)
    flipped = KittiTriplets(*drive, flip_prob=1.0, jitter_prob=0.0)
    for i in range(len(plain)):
        p, j, f = plain[i], jittered[i], flipped[i]
        assert not p["jittered"] and not p["flipped"] and j["jittered"] and f["flipped"]
        for fid in (-1, 0, 1):
            np.testing.assert_array_equal(p[("color_aug", fid, 0)], p[("color", fid, 0)])
            np.testing.assert_array_equal(j[("color", fid, 0)], p[("color", fid, 0)])
            assert np.abs(j[("color_aug", fid, 0)] - j[("color", fid, 0)]).max() > 0.01
            # The flip mirrors the resized frame, its LiDAR map and PDR exactly.
            np.testing.assert_array_equal(f[("color", fid, 0)], p[("color", fid, 0)][:, :, ::-1])
        np.testing.assert_array_equal(f["4beam"], p["4beam"][:, :, ::-1])
        # The resized frame is the written image: its mean colour survives the resize.
        written = frame_image(i + 1).reshape(-1, 3).mean(axis=0) / 255
        np.testing.assert_allclose(p[("color", 0, 0)].mean(axis=(1, 2)), written, atol=0.01)


def test_neighbours_are_the_adjacent_frames(drive):
    ds = KittiTriplets(*drive, flip_prob=0.0, jitter_prob=0.0)
    samples = [ds[i] for i in range(len(ds))]
    for before, after in zip(samples, samples[1:]):
        for key in ("color", "2channel"):
            np.testing.assert_array_equal(after[(key, -1, 0)], before[(key, 0, 0)])
            np.testing.assert_array_equal(before[(key, 1, 0)], after[(key, 0, 0)])
            assert not np.array_equal(before[(key, 0, 0)], after[(key, 0, 0)])


def test_lidar_map_and_pdr(drive):
    s = KittiTriplets(*drive)[1]
    lidar = s["4beam"][0]
    hit = lidar > 0
    # Four beams of a 64-beam scan: hundreds of returns, at plausible depths (metres/100).
    assert 200 < hit.sum() < 0.05 * H * W
    assert lidar[hit].min() > 0.0 and lidar[hit].max() < 1.2
    depth, confidence = s[("2channel", 0, 0)]
    sure = confidence == 1.0
    assert sure.any() and (sure <= hit).all()
    np.testing.assert_array_equal(depth[sure], lidar[sure])
    assert (confidence >= 0).all() and (confidence <= 1).all()
    # The PDR spreads each return: more pixels than the sparse map.
    assert (depth > 0).sum() > hit.sum()


def test_intrinsics(drive):
    ds = KittiTriplets(*drive)
    seen_flip = set()
    for epoch in range(6):
        ds.set_epoch(epoch)
        for i in range(len(ds)):
            s = ds[i]
            seen_flip.add(s["flipped"])
            for scale in range(4):
                w, h = W >> scale, H >> scale
                k = np.array(
                    [[0.58 * w, 0, 0.5 * w, 0], [0, 1.92 * h, 0.5 * h, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
                    dtype=np.float32,
                )
                # cx' = W - cx on a flip: the default centre maps to itself.
                np.testing.assert_array_equal(s[("K", scale)], k)
                np.testing.assert_allclose(s[("inv_K", scale)] @ s[("K", scale)], np.eye(4), atol=1e-6)
    assert seen_flip == {False, True}
    np.testing.assert_array_equal(
        s[("K", 0)], np.array([[371.2, 0, 320, 0], [0, 368.64, 96, 0], [0, 0, 1, 0], [0, 0, 0, 1]], np.float32)
    )


def test_draws_come_from_seed_epoch_and_index(drive):
    ds = KittiTriplets(*drive, jitter_prob=1.0)
    other = KittiTriplets(*drive, jitter_prob=1.0, cache_mib=0)
    first = ds[2]
    for again in (ds[2], other[2], other[-1]):  # from the cache, from the files
        assert again.keys() == first.keys()
        for key, value in first.items():
            if isinstance(value, np.ndarray):
                assert np.array_equal(again[key], value), key
            else:
                assert again[key] == value, key
    ds.set_epoch(1)
    assert ds.epoch == 1
    for i in range(len(ds)):
        ds.set_epoch(0)
        a = ds[i]
        ds.set_epoch(1)
        b = ds[i]
        assert not np.array_equal(a[("color_aug", 0, 0)], b[("color_aug", 0, 0)]), i
    assert KittiTriplets(*drive, epoch=1, jitter_prob=1.0)[0][("color_aug", 0, 0)].tobytes() == ds[0][("color_aug", 0, 0)].tobytes()
    # Over epochs and indices both flip and jitter outcomes occur; another seed draws others.
    ds = KittiTriplets(*drive)
    draws = {}
    for seed in (0, 1):
        ds = KittiTriplets(*drive, seed=seed)
        draws[seed] = []
        for epoch in range(8):
            ds.set_epoch(epoch)
            draws[seed] += [(ds[i]["flipped"], ds[i]["jittered"]) for i in range(len(ds))]
    assert {d[0] for d in draws[0]} == {False, True} and {d[1] for d in draws[0]} == {False, True}
    assert draws[0] != draws[1]


def test_threads_and_pickle_give_the_same_samples(drive):
    ds = KittiTriplets(*drive, epoch=3)
    serial = [ds[i][("color_aug", 0, 0)] for i in range(len(ds))]
    with ThreadPoolExecutor(3) as pool:
        threaded = list(pool.map(lambda i: ds[i][("color_aug", 0, 0)], range(len(ds))))
    assert all(np.array_equal(a, b) for a, b in zip(serial, threaded))
    back = pickle.loads(pickle.dumps(ds))
    assert back.epoch == 3 and len(back) == len(ds)
    assert np.array_equal(back[1][("color_aug", 0, 0)], serial[1])
    assert [np.array_equal(s[("color_aug", 0, 0)], a) for s, a in zip(ds, serial)] == [True] * 3
    assert "len=3" in repr(ds) and "epoch=3" in repr(ds)


def test_indexing(drive):
    ds = KittiTriplets(*drive, flip_prob=0.0, jitter_prob=0.0)
    assert ds[-1]["index"] == 2 and ds[-3]["index"] == 0
    assert np.array_equal(ds[-1]["4beam"], ds[2]["4beam"])
    for bad in (3, -4, 10**6):
        with pytest.raises(IndexError, match="out of range"):
            ds[bad]


def test_cache_stats(drive):
    ds = KittiTriplets(*drive)
    assert ds.cache_stats == {"hits": 0, "misses": 0, "frames": 0, "bytes": 0, "hit_rate": 0.0}
    ds[0]
    ds[1]  # frames 1, 2 again, 3 new
    stats = ds.cache_stats
    assert stats["misses"] == 4 and stats["hits"] == 2 and stats["frames"] == 4
    assert stats["bytes"] >= 4 * 3 * H * W and stats["hit_rate"] == pytest.approx(1 / 3)
    uncached = KittiTriplets(*drive, cache_mib=0)
    uncached[0]
    assert uncached.cache_stats["frames"] == 0


def test_other_sizes_and_beams(drive):
    with pytest.raises(ValueError, match="padded LiDAR map"):
        KittiTriplets(*drive, size=(96, 320))[0]
    small = KittiTriplets(*drive, size=(96, 320), beams=[16], alignment="aligned")[0]
    assert small[("color", 0, 0)].shape == (3, 96, 320) and small[("color", 0, 3)].shape == (3, 12, 40)
    assert small["4beam"].shape == (1, 96, 320)
    one = (small["4beam"] > 0).sum()
    four = (KittiTriplets(*drive, size=(96, 320), alignment="aligned")[0]["4beam"] > 0).sum()
    assert 0 < one < four
    np.testing.assert_allclose(small[("K", 0)][0, 0], 0.58 * 320, rtol=1e-6)


def test_bad_files_name_the_path(drive, tmp_path, reference):
    root, split = drive
    with pytest.raises(FileNotFoundError, match="no_such_split.txt"):
        KittiTriplets(root, tmp_path / "no_such_split.txt")
    # .jpg only: the PNG drive has none.
    ds = KittiTriplets(root, split, image_ext="jpg")
    with pytest.raises(FileNotFoundError, match=r"image_02/data/0000000000\.jpg: missing image_02 image"):
        ds[0]
    # A split line whose next frame has no image (the default tries .jpg, then .png).
    at_end = KittiTriplets(root, write_split(tmp_path / "end.txt", [4]))
    with pytest.raises(FileNotFoundError, match=r"0000000005\.jpg: missing image_02 image of frame 5 \(no \.png"):
        at_end[0]
    with pytest.raises(ValueError, match="frame -1 does not exist"):
        KittiTriplets(root, write_split(tmp_path / "start.txt", [0]))[0]
    # A corrupt image and a truncated scan.
    bad_root = tmp_path / "bad"
    images = make_drive(bad_root, reference, frames=[0, 1, 2])
    (images / "0000000002.png").write_bytes(b"not a png")
    bad_split = write_split(tmp_path / "bad.txt", [1])
    with pytest.raises(ValueError, match=r"0000000002\.png"):
        KittiTriplets(bad_root, bad_split)[0]
    (images / "0000000002.png").unlink()
    write_png(images / "0000000002.png", frame_image(2))
    scan = bad_root / DATE / DRIVE / "velodyne_points" / "data" / "0000000000.bin"
    scan.write_bytes(b"\0" * 20)
    with pytest.raises(ValueError, match=r"0000000000\.bin: truncated scan"):
        KittiTriplets(bad_root, bad_split)[0]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"size": (100, 640)}, "multiples of 32"),
        ({"size": (0, 640)}, "size must be"),
        ({"flip_prob": 1.5}, "flip_prob"),
        ({"jitter_prob": float("nan")}, "jitter.prob"),
        ({"image_ext": "bmp"}, "image_ext"),
        ({"beams": [-1]}, "non-negative"),
        ({"beams": "seven"}, "unknown beam set"),
        ({"seed": -1}, "seed"),
        ({"epoch": 2**64}, "epoch"),
        ({"cache_mib": -1}, "cache_mib"),
        ({"alignment": "centre"}, "alignment"),
    ],
)
def test_bad_settings_are_value_errors(drive, kwargs, message):
    with pytest.raises(ValueError, match=message):
        KittiTriplets(*drive, **kwargs)


def test_set_epoch_checks_its_argument(drive):
    ds = KittiTriplets(*drive)
    with pytest.raises(ValueError, match="epoch"):
        ds.set_epoch(-2)
    assert ds.epoch == 0
