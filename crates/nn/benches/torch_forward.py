"""PyTorch counterpart of crates/nn/benches/forward.rs: the same networks (written from the
architecture description in shared/reference, not from the reference code), the same input sizes,
eval mode, no_grad; prints one JSON line with min and median milliseconds.

  torch_forward.py THREADS HEIGHT WIDTH RUNS
"""
import json
import statistics
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

ENC = [64, 64, 128, 256, 512]
DEC = [16, 32, 64, 128, 256]


class Basic(nn.Module):
    def __init__(self, c_in, c_out, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.down = None
        if stride != 1 or c_in != c_out:
            self.down = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x):
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return F.relu(y + (x if self.down is None else self.down(x)))


class Encoder(nn.Module):
    def __init__(self, c_in):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        layers, c = [], 64
        for planes, stride in zip([64, 128, 256, 512], [1, 2, 2, 2]):
            layers.append(nn.Sequential(Basic(c, planes, stride), Basic(planes, planes, 1)))
            c = planes
        self.layers = nn.ModuleList(layers)

    def forward(self, x):
        x = (x - 0.45) / 0.225
        f = [F.relu(self.bn1(self.conv1(x)))]
        h = F.max_pool2d(f[0], 3, 2, 1)
        for layer in self.layers:
            h = layer(h)
            f.append(h)
        return f


def block(c_in, c_out):
    return nn.Sequential(nn.ReflectionPad2d(1), nn.Conv2d(c_in, c_out, 3), nn.ELU())


class Decoder(nn.Module):
    def __init__(self, deep=False, maps=0):
        super().__init__()
        self.maps = maps
        mk = (lambda i, o: nn.Sequential(block(i, i), block(i, o))) if deep else block
        self.up0, self.up1 = nn.ModuleList(), nn.ModuleList()
        for s in range(5):
            c0 = ENC[4] if s == 4 else DEC[s + 1]
            c1 = DEC[s] + (ENC[s - 1] if s > 0 else 0) + (maps if s <= 3 else 0)
            self.up0.append(mk(c0, DEC[s]))
            self.up1.append(mk(c1, DEC[s]))
        self.heads = nn.ModuleList(nn.Sequential(nn.ReflectionPad2d(1), nn.Conv2d(DEC[s], 1, 3)) for s in range(4))

    def forward(self, f, maps=None):
        x, out = f[4], [None] * 4
        for s in range(4, -1, -1):
            x = F.interpolate(self.up0[s](x), scale_factor=2, mode="nearest")
            parts = [x] + ([f[s - 1]] if s > 0 else []) + ([maps[s]] if maps is not None and s <= 3 else [])
            x = self.up1[s](torch.cat(parts, 1))
            if s <= 3:
                out[s] = torch.sigmoid(self.heads[s](x))
        return out


def timings_ms(fn, runs):
    for _ in range(3):
        fn()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1e3)
    # The minimum is the least disturbed by other load on a shared machine; the median is typical.
    return {"min": min(times), "median": statistics.median(times)}


def main():
    threads, h, w, runs = (int(a) for a in sys.argv[1:5])
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    enc, pdr_enc, dec = Encoder(3).eval(), Encoder(2).eval(), Decoder().eval()
    refine = Decoder(deep=True, maps=6).eval()
    color, pdr = torch.rand(1, 3, h, w), torch.rand(1, 2, h, w)
    with torch.no_grad():
        fused = [a + b for a, b in zip(enc(color), pdr_enc(pdr))]
        maps = [torch.rand(1, 6, h >> s, w >> s) for s in range(4)]
        depth_ms = timings_ms(lambda: dec([a + b for a, b in zip(enc(color), pdr_enc(pdr))]), runs)
        refine_ms = timings_ms(lambda: refine(fused, maps), runs)
    print(json.dumps({"torch": torch.__version__, "threads": threads, "depthnet_ms": depth_ms, "refinenet_ms": refine_ms}))


if __name__ == "__main__":
    main()
