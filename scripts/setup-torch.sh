#!/usr/bin/env bash
# Installs the PyTorch wheel that fd-nn (tch 0.24) links against into the git-ignored project venv
# `.venv-torch`, and points the stable link `.venv-torch/libtorch` at its `site-packages/torch`.
# .cargo/config.toml's LIBTORCH names that link, so no environment variable is needed afterwards.
# Also installs gloo's C++ headers (Debian's libgloo-dev), which fd-dist compiles against.
# Idempotent: does nothing when torch 2.11.0 is already importable from the venv.
set -euo pipefail

TORCH_VERSION="2.11.0"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv-torch"
py="$venv/bin/python"

have_torch() {
    [ -x "$py" ] && "$py" -W ignore -c "import torch; assert torch.__version__.startswith('$TORCH_VERSION')" 2>/dev/null
}

if have_torch; then
    echo "setup-torch: torch $TORCH_VERSION already in $venv"
else
    if [ ! -x "$py" ]; then
        echo "setup-torch: creating $venv"
        python3 -m venv "$venv"
    fi
    echo "setup-torch: installing torch==$TORCH_VERSION (about 5 GB, a few minutes)"
    "$venv/bin/pip" install --disable-pip-version-check --no-input --progress-bar off "torch==$TORCH_VERSION"
    have_torch || { echo "setup-torch: torch $TORCH_VERSION still not importable from $py" >&2; exit 1; }
fi

torch_dir="$("$py" -W ignore -c 'import os, torch; print(os.path.dirname(torch.__file__))' 2>/dev/null)"
if [ ! -f "$torch_dir/lib/libtorch_cpu.so" ]; then
    echo "setup-torch: $torch_dir/lib/libtorch_cpu.so not found" >&2
    exit 1
fi
# fd-dist compiles a shim over libtorch's c10d, whose ProcessGroupGloo.hpp includes gloo's own
# headers; the wheel ships gloo's code (inside libtorch_cpu.so) but not its headers.
gloo_header="${GLOO_INCLUDE_DIR:-/usr/include}/gloo/context.h"
if [ ! -f "$gloo_header" ]; then
    echo "setup-torch: installing gloo's headers (Debian package libgloo-dev)"
    sudo_cmd=""
    if [ "$(id -u)" != 0 ]; then
        command -v sudo >/dev/null || { echo "setup-torch: $gloo_header is missing; install libgloo-dev (needs root)" >&2; exit 1; }
        sudo_cmd="sudo"
    fi
    if ! $sudo_cmd apt-get install -y -q libgloo-dev >/dev/null; then
        $sudo_cmd apt-get update -q >/dev/null
        $sudo_cmd apt-get install -y -q libgloo-dev >/dev/null
    fi
    [ -f "$gloo_header" ] || { echo "setup-torch: $gloo_header still missing after installing libgloo-dev" >&2; exit 1; }
fi

# A relative link keeps the venv usable if the checkout is moved.
rel="${torch_dir#"$venv/"}"
ln -sfn "$rel" "$venv/libtorch"
echo "setup-torch: $venv/libtorch -> $rel"
