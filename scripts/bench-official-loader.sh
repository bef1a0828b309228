#!/usr/bin/env bash
# Sets up the git-ignored venv `.venv-bench` that scripts/bench_official_loader.py needs (the
# packages the official FusionDepth data loader imports, plus our `fusiondepth` package), then
# runs the benchmark with the arguments given, e.g.
#   bash scripts/bench-official-loader.sh --official /path/to/FusionDepth \
#       --data /path/to/kitti_raw --split /path/to/train_files.txt --ext both
#
# torch: the official loader needs it, and a fresh torch wheel is ~5 GB. When the project's
# `.venv-torch` (scripts/setup-torch.sh) already holds torch 2.11.0, its site-packages is put on
# this venv's path with a .pth file instead of installing a second copy; otherwise torch==2.11.0
# is installed here. torchvision is pinned to 0.26.0, the release built against torch 2.11.0
# (its wheel requires torch==2.11.0 exactly).
#
# Our package is built from this checkout (`pip install ./crates/python`, a release build of the
# Rust extension, several minutes on 2 cores the first time). Set FD_BENCH_OURS=/path/to/dir to
# build it from another source tree (e.g. an exported commit), or FD_BENCH_OURS=skip to leave
# whatever is installed alone. The venv location can be moved with FD_BENCH_VENV.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${FD_BENCH_VENV:-$root/.venv-bench}"
py="$venv/bin/python"
pip=("$py" -m pip install --disable-pip-version-check --no-input --progress-bar off --quiet)
TORCH_VERSION="2.11.0"
TORCHVISION_VERSION="0.26.0"

if [ ! -x "$py" ]; then
    echo "bench-official-loader: creating $venv"
    "${PYTHON:-python3}" -m venv "$venv"
fi

have_torch() {
    "$py" -W ignore -c "import torch; assert torch.__version__.startswith('$TORCH_VERSION')" 2>/dev/null
}
if ! have_torch; then
    shared="$root/.venv-torch"
    if [ -x "$shared/bin/python" ] && "$shared/bin/python" -W ignore -c \
        "import torch; assert torch.__version__.startswith('$TORCH_VERSION')" 2>/dev/null; then
        # Both venvs must be the same Python minor version for the compiled torch to load.
        ours="$("$py" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
        theirs="$("$shared/bin/python" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
        if [ "$ours" = "$theirs" ]; then
            site="$("$py" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
            shared_site="$("$shared/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
            echo "$shared_site" >"$site/_fd_bench_shared_torch.pth"
            echo "bench-official-loader: reusing torch $TORCH_VERSION from $shared"
        fi
    fi
fi
if ! have_torch; then
    echo "bench-official-loader: installing torch==$TORCH_VERSION (about 5 GB)"
    "${pip[@]}" "torch==$TORCH_VERSION"
fi

# What the official datasets/ package imports (mono_dataset.py, kitti_dataset.py and the
# completion loader that datasets/__init__.py pulls in): numpy, PIL, torchvision, skimage, cv2.
"${pip[@]}" numpy pillow scikit-image opencv-python-headless "torchvision==$TORCHVISION_VERSION"

ours="${FD_BENCH_OURS:-$root/crates/python}"
if [ "$ours" != "skip" ]; then
    echo "bench-official-loader: building our package from $ours"
    "${pip[@]}" "$ours"
fi

exec "$py" "$root/scripts/bench_official_loader.py" "$@"
