#!/usr/bin/env bash
# The CUDA check, as one command on a machine with an NVIDIA GPU (under 10 minutes there):
#   1. fails at once, saying why, when no GPU is visible (no nvidia-smi, no device, or a
#      CPU-only libtorch);
#   2. builds the release test and bench binaries;
#   3. runs the network parity tests on CUDA with TF32 off (tolerances: 4x the GPU's own
#      float32-vs-float64 spread, fd_testutil::spread) and the device-selection tests;
#   4. prints one table: stage-1 inference at 640x192 (batch 1 and 8) and a stage-1 training
#      step at 640x192, batch 12 (the official setting);
#   5. runs the libtorch GDC tests on the device (against the CPU solver and the official
#      Pseudo-LiDAR++ outputs) and times it against the CPU solver on 375x1242 frames;
#   6. trains 3 data-parallel steps with 2 ranks under torchrun on the device (gloo, the
#      gradient buckets through the host; NCCL is not bound yet).
# Usage: bash scripts/gpu-check.sh [cuda:N]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

device="${1:-cuda}"
fail() {
  echo "gpu-check: $*" >&2
  exit 3
}

if ! command -v nvidia-smi >/dev/null 2>&1; then
  fail "no GPU visible: nvidia-smi is not installed (this check needs an NVIDIA GPU and driver)"
fi
if ! gpus="$(nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>&1)" \
  || [ -z "$gpus" ]; then
  fail "no GPU visible: nvidia-smi found no device (${gpus:-no output})"
fi
echo "== GPU: $gpus"

bash scripts/setup-torch.sh
py=.venv-torch/bin/python
"$py" -W ignore -c 'import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)' \
  || fail "the project's torch ($("$py" -W ignore -c 'import torch; print(torch.__version__)')) sees no CUDA device"
echo "== torch $("$py" -W ignore -c 'import torch; print(torch.__version__, "CUDA", torch.version.cuda)')"

# TF32 would round convolution inputs to 10-bit mantissas and break float32 parity.
export NVIDIA_TF32_OVERRIDE=0
export FUSIONDEPTH_DEVICE="$device"

echo "== build (release)"
cargo build --release -p fd-nn -p fd-train -p fd-gdc-torch --tests --benches --quiet

echo "== network parity on $device (TF32 off)"
log="$(mktemp)"
trap 'rm -f "$log"' EXIT
status=0
cargo test --release -p fd-nn --test parity_eval --test pth -- --test-threads=1 >"$log" 2>&1 \
  || status=$?
grep -E '^(test |parity |test result)|panicked|SKIPPED' "$log" || true
[ "$status" -eq 0 ] || { tail -n 40 "$log"; fail "network parity failed on $device"; }
cargo test --release -p fd-nn --lib device --quiet >"$log" 2>&1 \
  || { cat "$log"; fail "device selection tests failed"; }

echo "== timings on $device"
cargo bench -p fd-train --bench device_table --quiet

echo "== GDC on libtorch, $device"
cargo test --release -p fd-gdc-torch --test against_cpu -- --test-threads=1 --nocapture >"$log" 2>&1 \
  || { tail -n 40 "$log"; fail "GDC on libtorch failed on $device"; }
grep -E '^(test |test result)|iterations' "$log" || true
FD_BENCH_FRAMES=6 cargo bench -p fd-gdc-torch --bench gdc_device --quiet

echo "== data-parallel train: 2 ranks on $device under torchrun (gloo)"
cargo build --release -p fusiondepth --quiet
dp="$(mktemp -d)"
target/release/fusiondepth synth --out "$dp/data" --frames 12 --width 416 --height 128 >/dev/null
# An explicit index puts both ranks on one GPU; plain `cuda` would give rank r cuda:r.
dp_device="$device"
[ "$dp_device" = cuda ] && dp_device=cuda:0
GLOO_SOCKET_IFNAME=lo .venv-torch/bin/torchrun --no-python --nproc-per-node 2 \
  --master-addr 127.0.0.1 --master-port 29533 target/release/fusiondepth train \
  --data "$dp/data" --split "$dp/data/splits/synth/train_files.txt" --out "$dp/run" \
  --size 384x128 --batch-size 2 --max-steps 3 --device "$dp_device" 2>&1 | grep -E '^(trained|error)' \
  || fail "data-parallel training failed on $device"
rm -rf "$dp"
