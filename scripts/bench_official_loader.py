#!/usr/bin/env python3
"""Side-by-side speed of the official FusionDepth training data loader and ours.

    python scripts/bench_official_loader.py --official /path/to/FusionDepth \
        --data /path/to/kitti_raw --split /path/to/train_files.txt [--ext png|jpg|both] \
        [--samples 48] [--rounds 3] [--prepare] [--dataloader W]

(scripts/bench-official-loader.sh makes a venv with what this needs and runs it.)

What is compared, per image format, on the same shuffled sample indices:
  official  ``datasets.KITTIRAWDataset.__getitem__`` of the official checkout, constructed the way
            its trainer.py constructs the training set (is_train=True, frame ids [0, -1, 1],
            4 scales, 192x640, the trainer's default options: 4-beam map and PDRs on);
  ours      ``fusiondepth.data.KittiTriplets.__getitem__`` twice: with the frame cache off
            (cache_mib=0, the like-for-like single pass: the official loader caches nothing) and
            with its default cache (cache_mib=2048: on this benchmark's few frames it is warm after
            round 1, which a full KITTI epoch of ~40k samples is not, so that column is an upper
            bound).
Each is timed single-threaded, interleaved A B C A B C ... for a few rounds, and the summary is
the median over rounds (round 1 also pays for the page cache). With --dataloader W both are also
timed inside torch.utils.data.DataLoader(num_workers=W, batch_size=4), the "PyTorch user swaps
the official dataset for ours" case.

The two do not do the same work, and the output says so: the official item also holds the
pyramid of every frame, the jittered copy of every scale and a full-resolution ``depth_gt``
projected from the 64-beam scan (logging only), and it reads precomputed 4-beam scans and PDR
files; ours builds only what the trainer consumes but samples the beams and computes the LiDAR map
and PDRs from the raw velodyne scan itself.

The official loader reads ``<drive>/4beam/%010d.bin`` and ``<drive>/2channel/{frame}_{side}_{flip}.npy``,
made offline by its sparsify.py and gen2channel.py; a plain KITTI raw tree lacks them. This script
makes them for the frames it uses with our package (fusiondepth.sparsify / lidar_map / pdr), in a
scratch tree of symlinks unless --prepare is given (then alongside the data, in the data root).
It exits 0 with a one-line reason when the official checkout or a needed Python package is
missing.
"""

# Thread counts are read when numpy/torch/the Rust extension start their pools, so they are set
# before any of them is imported: every loader is measured on one core.
import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "RAYON_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import importlib
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

NET_H, NET_W = 192, 640
BATCH_SIZE = 4


def say(msg=""):
    # Flushed at once: a run takes minutes and is often piped into a log.
    print(msg, flush=True)


def skip(reason):
    say(f"bench_official_loader: skipped: {reason}")
    sys.exit(0)


def loadavg():
    return "%.2f %.2f %.2f" % os.getloadavg()


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--official", default=os.environ.get("FUSIONDEPTH_OFFICIAL"),
                   help="checkout of github.com/AutoAILab/FusionDepth (default $FUSIONDEPTH_OFFICIAL)")
    p.add_argument("--data", required=True, type=Path, help="KITTI raw root (<date>/<drive>_sync/...)")
    p.add_argument("--split", required=True, type=Path,
                   help="split file, lines '<date>/<drive>_sync <frame> <l|r>'")
    p.add_argument("--ext", choices=("png", "jpg", "both"), default="both")
    p.add_argument("--samples", type=int, default=48, help="samples per round (drawn from the split)")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--prepare", action="store_true",
                   help="write the missing 4beam/ and 2channel/ inputs into the data root "
                        "instead of a scratch tree")
    p.add_argument("--dataloader", type=int, metavar="W",
                   help="also time both in a DataLoader(num_workers=W, batch_size=4)")
    a = p.parse_args()
    if a.samples < 1 or a.rounds < 1:
        p.error("--samples and --rounds must be at least 1")
    if a.dataloader is not None and a.dataloader < 0:
        p.error("--dataloader must be >= 0")
    if not a.data.is_dir():
        p.error(f"--data {a.data} is not a folder")
    if not a.split.is_file():
        p.error(f"--split {a.split} is not a file")
    return a


def check_imports():
    """All packages at once, so one run names everything that is missing."""
    wanted = [("numpy", "numpy"), ("PIL (pillow)", "PIL"), ("torch", "torch"),
              ("torchvision", "torchvision"), ("skimage (scikit-image)", "skimage"),
              # mono_dataset.py imports cv2 at the top, so the official loader needs it too.
              ("cv2 (opencv-python-headless)", "cv2"), ("our fusiondepth package", "fusiondepth")]
    missing = []
    for label, module in wanted:
        try:
            importlib.import_module(module)
        except Exception as e:  # an ImportError, or a broken install raising something else
            missing.append(f"{label} ({type(e).__name__}: {e})")
    if missing:
        skip("cannot import " + "; ".join(missing))


def read_split(path):
    # The official split files have CRLF endings; splitting on whitespace drops the '\r'.
    lines = []
    for n, raw in enumerate(path.read_text().splitlines(), 1):
        parts = raw.split()
        if not parts:
            continue
        if len(parts) != 3 or parts[2] not in ("l", "r"):
            sys.exit(f"bench_official_loader: {path}:{n}: expected '<date>/<drive>_sync <frame> <l|r>', got {raw!r}")
        lines.append((parts[0], int(parts[1]), parts[2]))
    if not lines:
        sys.exit(f"bench_official_loader: {path} has no samples")
    return lines


# ----------------------------------------------------------------------------------------------
# The official loader's precomputed inputs


def official_inputs(lines, indices, frame_ids):
    """What the official __getitem__ reads besides images and velodyne: the 4-beam scan of
    frame 0 (``get_4beam``) and, for every frame of the triplet, the PDR of the sample's side in
    both flip states (``load_4beam_2channel`` with the drawn flip), keyed by the scan they come
    from."""
    bins, pdrs = set(), {}
    for i in indices:
        folder, frame, side = lines[i]
        bins.add((folder, frame))
        for f in frame_ids:
            for flip in (False, True):
                pdrs.setdefault((folder, frame + f), set()).add((side, flip))
    return bins, pdrs


def bin_path(root, folder, frame):
    return root / folder / "4beam" / f"{frame:010d}.bin"


def pdr_path(root, folder, frame, side, flip):
    # The official name: unpadded frame number and Python's str() of the flip flag.
    return root / folder / "2channel" / f"{frame}_{side}_{flip}.npy"


def missing_inputs(root, bins, pdrs):
    miss = [bin_path(root, *b) for b in bins if not bin_path(root, *b).is_file()]
    for (folder, frame), wants in pdrs.items():
        miss += [pdr_path(root, folder, frame, s, fl) for s, fl in wants
                 if not pdr_path(root, folder, frame, s, fl).is_file()]
    return miss


def scratch_tree(data, out, folders):
    """A kitti_data tree that reads through to the user's data (symlinks) but gets its own,
    real 4beam/ and 2channel/ folders, so nothing is written into the data."""
    for folder in sorted(folders):
        date, drive = folder.split("/")
        src_date, dst_date = data / date, out / date
        dst_date.mkdir(parents=True, exist_ok=True)
        for entry in src_date.iterdir():
            if entry.is_file() and not (dst_date / entry.name).exists():
                (dst_date / entry.name).symlink_to(entry.resolve())
        dst_drive = dst_date / drive
        dst_drive.mkdir(exist_ok=True)
        for entry in (src_date / drive).iterdir():
            if entry.name not in ("4beam", "2channel") and not (dst_drive / entry.name).exists():
                (dst_drive / entry.name).symlink_to(entry.resolve())


def make_inputs(data, out, bins, pdrs):
    """4-beam scans and PDRs from the raw velodyne scans with our package: the beam rows are the
    released FusionDepth set (2, 7, 12, 16 of the 64x1024 grid, sparsify's default), the map is
    the official padded 384x1280 projection max-pooled to 192x640 (lidar_map "pad"), flipped
    before the PDR for the True file as gen2channel.py does. Only existing files are skipped."""
    import numpy as np
    import fusiondepth as fd

    calibs, made = {}, 0
    for folder, frame in sorted(pdrs.keys() | bins):
        wants = pdrs.get((folder, frame), set())
        todo = [(s, fl) for s, fl in wants if not pdr_path(out, folder, frame, s, fl).is_file()]
        need_bin = (folder, frame) in bins and not bin_path(out, folder, frame).is_file()
        if not todo and not need_bin:
            continue
        velo = data / folder / "velodyne_points" / "data" / f"{frame:010d}.bin"
        four = fd.sparsify(fd.read_velodyne(velo))
        if need_bin:
            bin_path(out, folder, frame).parent.mkdir(parents=True, exist_ok=True)
            fd.write_velodyne(bin_path(out, folder, frame), four)
            made += 1
        date = folder.split("/")[0]
        if date not in calibs:
            calibs[date] = fd.read_calib(data / date)
        for side, flip in sorted(todo):
            lidar = fd.lidar_map(four, calibs[date], cam=2 if side == "l" else 3,
                                 net_size=(NET_H, NET_W), alignment="pad", flip=flip)
            pdr = np.ascontiguousarray(fd.pdr(lidar), dtype=np.float32)  # (2, 192, 640)
            target = pdr_path(out, folder, frame, side, flip)
            target.parent.mkdir(parents=True, exist_ok=True)
            # Temporary name then rename: an interrupted run leaves no half-written .npy behind.
            tmp = target.with_name(target.name + ".part.npy")
            np.save(tmp, pdr)
            os.replace(tmp, target)
            made += 1
    return made


# ----------------------------------------------------------------------------------------------
# The loaders


def import_official(checkout):
    """The official datasets package, imported from the checkout. Two names it uses were removed
    from today's libraries; they are put back as the aliases they were (same filter, same type),
    and the caller prints which."""
    import numpy as np
    from PIL import Image

    shims = []
    if not hasattr(Image, "ANTIALIAS"):  # Pillow 10 removed it; it was LANCZOS all along
        Image.ANTIALIAS = Image.LANCZOS
        shims.append("PIL.Image.ANTIALIAS = LANCZOS")
    if "int" not in np.__dict__:  # numpy 1.24 removed np.int (kitti_utils.generate_depth_map uses it)
        np.int = int
        shims.append("numpy.int = int")
    sys.path.insert(0, str(checkout))
    datasets = importlib.import_module("datasets")
    options = importlib.import_module("options")
    for mod in (datasets, options):
        if not str(Path(mod.__file__).resolve()).startswith(str(checkout.resolve())):
            sys.exit(f"bench_official_loader: '{mod.__name__}' was imported from {mod.__file__}, "
                     f"not from the checkout {checkout} (another package of that name is installed)")
    # The trainer's defaults (need_4beam and need_2_channel on, nbeams 4, frame_ids [0, -1, 1]).
    opt = options.MonodepthOptions().parser.parse_args([])
    return datasets, opt, shims


def checkout_revision(checkout):
    # Only the checkout's own repository counts: a tarball unpacked inside some other git work
    # tree would otherwise report that tree's commit.
    try:
        top, rev = subprocess.run(["git", "-C", str(checkout), "rev-parse", "--show-toplevel",
                                   "--short", "HEAD"], capture_output=True, text=True,
                                  check=True).stdout.split()
        if Path(top).resolve() == checkout.resolve():
            return "commit " + rev
    except Exception:
        pass
    return "not a git work tree, commit unknown"


def official_dataset(datasets, opt, filenames, ext):
    opt.png = ext == "png"
    # data_path is relative, as in the trainer (its default 'kitti_data'): the process runs in a
    # folder whose kitti_data is the tree to read.
    return datasets.KITTIRAWDataset("kitti_data", filenames, NET_H, NET_W, opt.frame_ids, 4,
                                    is_train=True, img_ext="." + ext, opt=opt)


def image_path(root, line, ext):
    folder, frame, side = line
    return root / folder / f"image_0{2 if side == 'l' else 3}" / "data" / f"{frame:010d}.{ext}"


def time_getitem(ds, indices):
    t0 = time.perf_counter()
    for i in indices:
        ds[i]
    return len(indices) / (time.perf_counter() - t0)


def time_loader(loader):
    n, t0 = 0, time.perf_counter()
    for batch in loader:
        n += len(batch[("K", 0)])
    return n / (time.perf_counter() - t0)


def describe(sample):
    shapes = {k: tuple(v.shape) for k, v in sample.items() if hasattr(v, "shape")}
    main = [("color_aug", 0, 0), ("2channel", 0, 0), "4beam"]
    return "%d keys (%s)" % (len(sample), ", ".join(f"{k}: {shapes.get(k, 'absent')}" for k in main))


def run_format(ext, args, lines, indices, checkout_tools, ours_cls):
    datasets, opt = checkout_tools
    import torch

    probe = image_path(args.data, lines[indices[0]], ext)
    if not probe.is_file():
        say(f"== {ext}: skipped, no .{ext} images (looked for {probe})")
        return None
    filenames = [f"{folder} {frame} {side}" for folder, frame, side in lines]
    columns = [("official", official_dataset(datasets, opt, filenames, ext))]
    if ours_cls is not None:
        columns.append(("ours, cache off", ours_cls(args.data, args.split, size=(NET_H, NET_W),
                                                     image_ext=ext, seed=args.seed, cache_mib=0)))
        columns.append(("ours, default cache", ours_cls(args.data, args.split, size=(NET_H, NET_W),
                                                         image_ext=ext, seed=args.seed)))
        for name, ds in columns[1:]:
            if len(ds) != len(columns[0][1]):
                sys.exit(f"bench_official_loader: {name} has {len(ds)} samples, the official "
                         f"loader {len(columns[0][1])}: the indices would not match")

    say(f"== {ext}")
    # One untimed item each: lazy initialisation and the first file reads are not the loader.
    for name, ds in columns:
        say(f"  {name:20s} item: {describe(ds[indices[0]])}")

    rates = {name: [] for name, _ in columns}
    for r in range(args.rounds):
        parts = []
        for name, ds in columns:
            if hasattr(ds, "set_epoch"):
                ds.set_epoch(r)  # a new epoch's flips and jitter, as a trainer would ask for
            rate = time_getitem(ds, indices)
            rates[name].append(rate)
            parts.append(f"{name} {rate:6.2f}/s")
        say(f"  round {r + 1}: " + "  ".join(parts) + f"  (load {loadavg()})")

    summary = {name: statistics.median(v) for name, v in rates.items()}
    base = summary["official"]
    line = f"{ext}: official {base:.2f} samples/s"
    for name, _ in columns[1:]:
        line += f", {name} {summary[name]:.2f} samples/s = {summary[name] / base:.2f}x official"
    say(line + f" (median of {args.rounds} rounds, 1 thread, load {loadavg()})")
    if ours_cls is None:
        say(f"{ext}: ours not timed (see above)")

    if args.dataloader is not None:
        w = args.dataloader
        from torch.utils.data import DataLoader, Subset
        loaders = []
        for name, ds in columns[:2]:  # official and ours with the cache off
            # A worker that hangs (e.g. a thread pool that did not survive the fork) raises after
            # `timeout` seconds instead of blocking the run; the column is then reported failed.
            loaders.append((name, DataLoader(Subset(ds, indices), batch_size=BATCH_SIZE, shuffle=False,
                                             num_workers=w, persistent_workers=w > 0,
                                             timeout=300 if w > 0 else 0)))
        dl_rates = {name: [] for name, _ in loaders}
        failed = {}
        for r in range(args.rounds):
            parts = []
            for name, loader in loaders:
                if name in failed:
                    continue
                try:
                    rate = time_loader(loader)
                except Exception as e:
                    failed[name] = f"{type(e).__name__}: {e}".splitlines()[0]
                    parts.append(f"{name} failed ({failed[name]})")
                    continue
                dl_rates[name].append(rate)
                parts.append(f"{name} {rate:6.2f}/s")
            say(f"  DataLoader(num_workers={w}) round {r + 1}: " + "  ".join(parts)
                + f"  (load {loadavg()})")
        dl = {name: statistics.median(v) for name, v in dl_rates.items() if name not in failed}
        line = f"{ext} DataLoader(num_workers={w}, batch_size={BATCH_SIZE}):"
        for name, _ in loaders:
            if name in failed:
                line += f" {name} failed ({failed[name]});"
            elif name == "official" or "official" not in dl:
                line += f" {name} {dl[name]:.2f} samples/s;"
            else:
                line += f" {name} {dl[name]:.2f} samples/s = {dl[name] / dl['official']:.2f}x official;"
        line = line.rstrip(";")
        start = "; round 1 includes starting the workers" if w > 0 else ""
        say(line + f" (median of {args.rounds} rounds{start}; load {loadavg()})")
        del loaders
    return summary


def main():
    args = parse_args()
    if not args.official:
        skip("no official checkout given (--official PATH or FUSIONDEPTH_OFFICIAL)")
    checkout = Path(args.official).expanduser()
    if not (checkout / "datasets" / "kitti_dataset.py").is_file() or not (checkout / "options.py").is_file():
        skip(f"the official checkout is missing: {checkout} has no datasets/kitti_dataset.py and options.py")
    check_imports()

    import torch
    import cv2
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    import fusiondepth as fd

    try:
        from fusiondepth.data import KittiTriplets as ours_cls
        ours_note = f"fusiondepth {fd.__version__} KittiTriplets"
    except Exception as e:
        ours_cls = None
        ours_note = f"ours skipped: fusiondepth.data.KittiTriplets cannot be imported ({type(e).__name__}: {e})"

    datasets, opt, shims = import_official(checkout)
    rev = checkout_revision(checkout)
    lines = read_split(args.split)
    rng = random.Random(args.seed)
    indices = rng.sample(range(len(lines)), min(args.samples, len(lines)))
    data = args.data.resolve()
    args.data = data

    say(f"bench_official_loader: official FusionDepth at {checkout} ({rev}); {ours_note}")
    say(f"data {data}, split {args.split} ({len(lines)} lines); load average at start {loadavg()}")
    say("single-threaded: torch.set_num_threads(1), cv2.setNumThreads(1), "
        "OMP/MKL/OPENBLAS/RAYON_NUM_THREADS=1")
    if shims:
        say("official code run with aliases for names today's libraries removed: " + ", ".join(shims))
    if list(opt.frame_ids) != [0, -1, 1]:
        sys.exit(f"bench_official_loader: the checkout's default frame_ids are {opt.frame_ids}, expected [0, -1, 1]")

    bins, pdrs = official_inputs(lines, indices, opt.frame_ids)
    missing = missing_inputs(data, bins, pdrs)
    with tempfile.TemporaryDirectory(prefix="fd-bench-official-") as work:
        work = Path(work)
        t0 = time.perf_counter()
        if not missing:
            tree, how = data, "all present in the data root, used as they are (nothing written)"
        elif args.prepare:
            tree = data
            made = make_inputs(data, data, bins, pdrs)
            how = f"{made} missing files written into the data root (--prepare)"
        else:
            tree = work / "kitti_data_scratch"
            scratch_tree(data, tree, {folder for folder, _ in pdrs})
            made = make_inputs(data, tree, bins, pdrs)
            how = (f"{made} files made in a scratch tree {tree} (symlinks to the data plus its own "
                   f"4beam/ and 2channel/; deleted at exit; --prepare writes them into the data root)")
        if missing:
            how += (f", {time.perf_counter() - t0:.1f} s, with fusiondepth.sparsify (rows 2,7,12,16), "
                    f"lidar_map(alignment='pad') and pdr: (2, {NET_H}, {NET_W}) float32, the official "
                    "shape and dtype; the content is our implementation's, which only matters for timing here")
        say(f"official inputs (4beam/*.bin of frame 0, 2channel/*.npy of frames -1,0,+1 x flip): {how}")
        # The official code opens 'kitti_data/...' relative to the working directory.
        (work / "kitti_data").symlink_to(tree)
        os.chdir(work)

        order = "official / ours cache off / ours default cache" if ours_cls else "official only"
        say(f"{len(indices)} samples (shuffled, seed {args.seed}) x {args.rounds} rounds per format, "
            f"interleaved {order} over the same indices")
        say("work per item: official = 3 frames x 4 scales, colour + jittered copies, 4beam map from "
            "the precomputed .bin, 4 PDR .npy loads, depth_gt projected from the 64-beam scan; "
            "ours = what the trainer reads (colour frames -1,0,+1 at scale 0, frame 0 at scales 1-3, "
            "jittered frames at scale 0, 4beam map and 3 PDRs computed from the raw scan)")
        random.seed(args.seed)
        torch.manual_seed(args.seed)
        exts = ("png", "jpg") if args.ext == "both" else (args.ext,)
        for ext in exts:
            run_format(ext, args, lines, indices, (datasets, opt), ours_cls)
        os.chdir("/")
    say(f"load average at end {loadavg()}")


if __name__ == "__main__":
    main()
