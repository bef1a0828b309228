#!/usr/bin/env bash
# The project's test command (README, .ci/run): installs what the build needs when it is absent
# (libtorch from PyPI into a git-ignored venv, for the fd-nn crate), then runs the same checks as CI:
# formatting, clippy with warnings as errors, the API docs, the Python package's tests, and every test of the
# workspace (all failures listed).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

if [ -f scripts/setup-torch.sh ] && [ -d crates/nn ]; then
  bash scripts/setup-torch.sh
fi

# Float32 parity depends on the CPU's kernels (the tolerances are derived on the machine itself):
# say which CPU and which libtorch kernel level a run had, so a red run on another machine can
# be compared.
cpu_model="$(lscpu 2>/dev/null | sed -n 's/^Model name:[[:space:]]*//p' | head -n 1)"
[ -n "$cpu_model" ] || cpu_model="$(sed -n 's/^model name[[:space:]]*:[[:space:]]*//p' /proc/cpuinfo 2>/dev/null | head -n 1)"
echo "== machine: ${cpu_model:-unknown CPU}, $(nproc 2>/dev/null || echo '?') cores"
if [ -x .venv-torch/bin/python ]; then
  simd="$(.venv-torch/bin/python -W ignore -c 'import torch; print(torch.backends.cpu.get_cpu_capability())' 2>/dev/null || echo unknown)"
  echo "== libtorch $(.venv-torch/bin/python -W ignore -c 'import torch; print(torch.__version__)' 2>/dev/null || echo '?'), CPU kernels: $simd"
fi

echo "== cargo fmt --check"
cargo fmt --all --check
echo "== cargo clippy"
cargo clippy --workspace --all-targets --quiet -- -D warnings
echo "== cargo doc (broken or private intra-doc links are errors)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --quiet
echo "== torch-free binary (cargo build -p fusiondepth --no-default-features)"
# Built first and copied aside: the test step below rebuilds the default binary in place.
cargo clippy -p fusiondepth --no-default-features --quiet -- -D warnings
cargo build -p fusiondepth --no-default-features --quiet
torch_deps="$(cargo tree -p fusiondepth --no-default-features | grep -c torch || true)"
[ "$torch_deps" = 0 ] || { echo "the torch-free build depends on torch ($torch_deps lines)"; exit 1; }
# Cargo's output folder: `target/` unless the caller set CARGO_TARGET_DIR.
target_dir="${CARGO_TARGET_DIR:-target}"
mkdir -p "$target_dir/lite"
cp "$target_dir/debug/fusiondepth" "$target_dir/lite/fusiondepth"
bash scripts/lite-smoke.sh "$target_dir/lite/fusiondepth"
echo "== python package (pip install ./crates/python, pytest)"
bash scripts/test-python.sh
echo "== cargo test"
# Every failing test binary is listed, not only the first.
cargo test --workspace --no-fail-fast
