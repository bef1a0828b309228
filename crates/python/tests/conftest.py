"""Shared helpers of the fusiondepth Python tests: where the parity fixtures are, and readers.

The fixtures are found like the Rust tests find them (``fd_testutil::shared_dir``):
``$FUSIONDEPTH_SHARED`` if set, else ``../shared`` beside the repository. Tests that need them are
skipped with a message when they are absent, and fail under ``CI`` (where a skip would hide a
broken parity check).
"""

import json
import os
import struct
from pathlib import Path

import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parents[3]


def fixture_dir(name: str) -> Path:
    env = os.environ.get("FUSIONDEPTH_SHARED")
    shared = Path(env) if env else REPO_ROOT.parent / "shared"
    found = shared / "fixtures" / name
    if not found.is_dir():
        message = (
            f"fixture folder `shared/fixtures/{name}` not found "
            "(set FUSIONDEPTH_SHARED to the shared folder)"
        )
        if os.environ.get("CI"):
            pytest.fail(message + "; CI must run the parity tests")
        pytest.skip(message)
    return found


_SAFETENSORS_DTYPES = {
    "F16": "<f2",
    "F32": "<f4",
    "F64": "<f8",
    "I32": "<i4",
    "I64": "<i8",
    "U8": "u1",
    "BOOL": "?",
}


def read_safetensors(path: Path) -> dict:
    """Every tensor of a safetensors file as a numpy array (the format: an 8-byte little-endian
    header length, a JSON header of dtype/shape/byte range, then the raw data)."""
    raw = path.read_bytes()
    (header_len,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + header_len])
    base = 8 + header_len
    tensors = {}
    for key, info in header.items():
        if key == "__metadata__":
            continue
        start, end = info["data_offsets"]
        dtype = np.dtype(_SAFETENSORS_DTYPES[info["dtype"]])
        tensors[key] = np.frombuffer(raw[base + start : base + end], dtype=dtype).reshape(info["shape"])
    return tensors


def dense(idx: np.ndarray, values: np.ndarray, shape, fill=0.0) -> np.ndarray:
    """A float32 map of `shape` from COO flat indices and values, `fill` elsewhere."""
    out = np.full(int(np.prod(shape)), fill, dtype=np.float32)
    out[idx.astype(np.int64)] = values.astype(np.float32)
    return out.reshape(shape)


class Reference:
    """`shared/fixtures/reference`: the official FusionDepth/monodepth2 pre-processing and
    evaluation outputs on one KITTI-format frame."""

    def __init__(self, root: Path):
        self.root = root
        self.tensors = read_safetensors(root / "pre_and_eval_fixtures.safetensors")
        self.results = json.loads((root / "pre_and_eval_results.json").read_text())


class GdcFixtures:
    """`shared/fixtures/gdc`: synthetic inputs and Pseudo-LiDAR++ `GDC()` outputs."""

    def __init__(self, root: Path):
        self.root = root
        self.meta = json.loads((root / "meta.json").read_text())

    def npy(self, stem: str, res: str) -> np.ndarray:
        return np.load(self.root / f"{stem}_{res}.npy")

    def P(self, res: str) -> np.ndarray:
        return np.array(self.meta[res]["P"], dtype=np.float64)


class PlppCalibration:
    """The attributes Pseudo-LiDAR++'s `Calibration` gives GDC, from the fixture's meta.json."""

    def __init__(self, meta: dict):
        for key in ("f_u", "f_v", "c_u", "c_v", "b_x", "b_y"):
            setattr(self, key, meta[key])
        self.P = np.array(meta["P"], dtype=np.float64)


@pytest.fixture(scope="session")
def reference() -> Reference:
    return Reference(fixture_dir("reference"))


@pytest.fixture(scope="session")
def gdc_fixtures() -> GdcFixtures:
    return GdcFixtures(fixture_dir("gdc"))
