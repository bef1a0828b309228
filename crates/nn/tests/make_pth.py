"""Test-time generator of genuine PyTorch checkpoints for fd-nn's .pth reader tests.

Run by crates/nn/tests/pth.rs with the project venv's torch (scripts/setup-torch.sh); nothing it
writes is committed.

  make_pth.py dtypes OUTDIR           zip.pth + legacy.pth with many dtypes/layouts, expected.json
  make_pth.py official BUNDLE OUTDIR  the 7 official state_dicts rebuilt from the fixture's f16
                                      safetensors (README section 2.2), saved as .pth files the way
                                      the trainer saves them
"""
import collections
import json
import struct
import sys

import torch


def dtypes(out):
    base = torch.arange(24, dtype=torch.float32).reshape(4, 6) / 7.0 - 1.0
    sd = collections.OrderedDict()
    sd["f32"] = base.clone()
    sd["f16"] = (base * 3).half()
    sd["bf16"] = (base * 5).bfloat16()
    sd["f64"] = base.double() / 3.0
    sd["i64_scalar"] = torch.tensor(1000, dtype=torch.int64)
    sd["i32"] = torch.arange(-3, 3, dtype=torch.int32)
    sd["u8"] = torch.arange(250, 256, dtype=torch.uint8)
    sd["bool"] = torch.tensor([True, False, True])
    sd["transposed"] = base.t()  # non-contiguous view, shares the storage of `base`
    sd["row_slice"] = base[2:, 1:5]  # storage offset and row stride
    sd["base"] = base
    sd["param"] = torch.nn.Parameter(base[0] * 2)
    sd["empty"] = torch.zeros(0, 3)
    sd["f32_scalar"] = torch.tensor(-2.5)
    sd["height"] = 96
    sd["use_stereo"] = False
    expected = {}
    for k, v in sd.items():
        if isinstance(v, torch.Tensor):
            expected[k] = {
                "dtype": str(v.dtype).replace("torch.", ""),
                "shape": list(v.shape),
                # Raw little-endian bytes: exact for every dtype (JSON floats need not be).
                "bytes": v.detach().contiguous().reshape(-1).view(torch.uint8).tolist(),
            }
    torch.save(sd, f"{out}/zip.pth")
    torch.save(sd, f"{out}/legacy.pth", _use_new_zipfile_serialization=False)
    with open(f"{out}/expected.json", "w") as f:
        json.dump(expected, f)


def read_bundle(path):
    with open(path, "rb") as f:
        data = f.read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    meta = header.pop("__metadata__", {})
    kinds = {"F16": torch.float16, "I64": torch.int64, "F32": torch.float32}
    out = {}
    for k, v in header.items():
        a, b = v["data_offsets"]
        buf = bytearray(data[8 + n + a : 8 + n + b])
        t = torch.frombuffer(buf, dtype=kinds[v["dtype"]]).reshape(v["shape"]) if b > a else torch.zeros(v["shape"], dtype=kinds[v["dtype"]])
        out[k] = t.float() if t.is_floating_point() else t
    return out, meta


def official(bundle, out):
    st, meta = read_bundle(bundle)

    def sub(prefix):
        return collections.OrderedDict((k[len(prefix) :], v) for k, v in st.items() if k.startswith(prefix))

    enc = sub("encoder.")
    # The real checkpoints carry the unused classifier.
    enc["encoder.fc.weight"] = torch.zeros(1000, 512)
    enc["encoder.fc.bias"] = torch.zeros(1000)
    dicts = {}
    e = collections.OrderedDict(enc)
    e["height"] = int(meta["encoder.height"])
    e["width"] = int(meta["encoder.width"])
    e["use_stereo"] = meta["encoder.use_stereo"] == "True"
    dicts["encoder"] = e
    for stem in ["beam_encoder", "pose_encoder", "beam_encoder_pose"]:
        d = collections.OrderedDict(enc)
        d["encoder.conv1.weight"] = st[f"{stem}.encoder.conv1.weight"]
        dicts[stem] = d
    dicts["depth"] = sub("depth.")
    dicts["pose"] = sub("pose.")
    r = sub("refine2d_decoder.")
    for n in range(3):
        for p in ["weight", "bias"]:
            r[f"decoder.{n}.1.conv.conv.{p}"] = st[f"depth.decoder.{n}.conv.conv.{p}"]
    dicts["refine2d_decoder"] = r
    for i, (stem, d) in enumerate(dicts.items()):
        # Alternate the two container formats users meet (torch >= 1.6 zip, older legacy).
        torch.save(d, f"{out}/{stem}.pth", _use_new_zipfile_serialization=(i % 2 == 0))


if __name__ == "__main__":
    if sys.argv[1] == "dtypes":
        dtypes(sys.argv[2])
    elif sys.argv[1] == "official":
        official(sys.argv[2], sys.argv[3])
    else:
        raise SystemExit(f"unknown mode {sys.argv[1]}")
