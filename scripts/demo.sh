#!/usr/bin/env bash
# The main job end to end on built-in synthetic data (README quick start): installs libtorch when it
# is absent (scripts/setup-torch.sh), builds the binary in release mode, then runs
# `fusiondepth demo`: a small KITTI-format drive is generated, a stage-1 model is trained on it for a
# few minutes, evaluated next to the no-learning baselines (with and without GDC), and depth/error
# images plus a metrics table are written under the output folder (default ./demo).
# Extra arguments go to `fusiondepth demo` (e.g. --train-steps 100 --out /tmp/demo).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup-torch.sh
cargo run --release -p fusiondepth -- demo "$@"
