"""PyTorch counterpart of crates/nn/benches/forward.rs: the same networks and the same inference
work the official code does (written from the architecture description, not from the reference
code), the same input sizes, eval mode, no_grad; prints one JSON line with min and median
milliseconds.

- stage1: image and PDR encoders, the fused depth decoder (all four heads, as the official
  DepthDecoder computes them).
- stage2: the official refiner's inference: both encoders, the depth decoder on the image
  features alone, the 6-channel refine maps (LiDAR median ratio over the Garg window, max-pooled
  disparity, back-projected x/y/z, pooled PDR), the deep refine decoder on the fused features.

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
        # In place, as torchvision's BasicBlock (ReLU(inplace=True), out += identity).
        y = F.relu(self.bn1(self.conv1(x)), inplace=True)
        y = self.bn2(self.conv2(y))
        y += x if self.down is None else self.down(x)
        return F.relu(y, inplace=True)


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
        f = [F.relu(self.bn1(self.conv1(x)), inplace=True)]
        h = F.max_pool2d(f[0], 3, 2, 1)
        for layer in self.layers:
            h = layer(h)
            f.append(h)
        return f


def block(c_in, c_out):
    # monodepth2's ConvBlock: ELU(inplace=True).
    return nn.Sequential(nn.ReflectionPad2d(1), nn.Conv2d(c_in, c_out, 3), nn.ELU(inplace=True))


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


def max_pool_times(x, times):
    for _ in range(times):
        x = F.max_pool2d(x, 2, 2, ceil_mode=True)
    return x


def backproject(depth, inv_k):
    b, _, h, w = depth.shape
    v, u = torch.meshgrid(torch.arange(h, dtype=depth.dtype), torch.arange(w, dtype=depth.dtype), indexing="ij")
    pix = torch.stack([u.flatten(), v.flatten(), torch.ones(h * w, dtype=depth.dtype)], 0)
    rays = inv_k[:, :3, :3] @ pix
    return (depth.view(b, 1, h * w) * rays).view(b, 3, h, w)


def inv_k_at(h, w, s):
    fx, fy, cx, cy = 0.58 * (w >> s), 1.92 * (h >> s), 0.5 * (w >> s), 0.5 * (h >> s)
    k = torch.tensor([[fx, 0, cx, 0], [0, fy, cy, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=torch.float64)
    return torch.linalg.inv(k).float().unsqueeze(0)


def refine_maps(disp0, lidar_div100, pdr, inv_k):
    b, _, h, w = disp0.shape
    r0, r1 = 78 * h // 192, 190 * h // 192
    c0, c1 = 23 * w // 640, 617 * w // 640
    window = torch.zeros_like(lidar_div100, dtype=torch.bool)
    window[:, :, r0:r1, c0:c1] = True
    mask = (lidar_div100 > 0) & window
    lidar_median = torch.median(lidar_div100[mask] * 100)
    maps = []
    for s in range(4):
        disp_s = max_pool_times(disp0, s)
        hs, ws = disp_s.shape[2:]
        depth = 1 / (0.01 + 9.99 * F.interpolate(disp_s, [h, w], mode="bilinear", align_corners=False))
        depth = depth * (lidar_median / torch.median(depth[mask]))
        disp_ch = (F.interpolate(1 / depth, [hs, ws], mode="bilinear", align_corners=False) - 0.01) / 9.9
        xyz = backproject(max_pool_times(depth, s), inv_k[s])
        xyz_n = torch.cat([xyz[:, :1] / 30, xyz[:, 1:2] / 2, (xyz[:, 2:] - 40) / 40], 1)
        maps.append(torch.cat([disp_ch, xyz_n, max_pool_times(pdr, s)], 1))
    return maps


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
    # A sparse map as dense as 4 beams at 192x640 (about 2 % of the pixels), 5 to 80 m.
    lidar_div100 = (torch.rand(1, 1, h, w) * 0.75 + 0.05) * (torch.rand(1, 1, h, w) < 0.02).float()
    inv_k = [inv_k_at(h, w, s) for s in range(4)]

    def stage1():
        return dec([a + b for a, b in zip(enc(color), pdr_enc(pdr))])[0]

    def stage2():
        image, beam = enc(color), pdr_enc(pdr)
        initial = dec(image)[0]
        maps = refine_maps(initial, lidar_div100, pdr, inv_k)
        return refine([a + b for a, b in zip(image, beam)], maps)[0]

    with torch.no_grad():
        stage1_ms = timings_ms(stage1, runs)
        stage2_ms = timings_ms(stage2, runs)
    print(json.dumps({"torch": torch.__version__, "threads": threads, "stage1_ms": stage1_ms, "stage2_ms": stage2_ms}))


if __name__ == "__main__":
    main()
