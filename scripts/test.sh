#!/usr/bin/env bash
# The project's test command (README, .ci/run): installs what the build needs when it is absent
# (libtorch from PyPI into a git-ignored venv, for the fd-nn crate), then runs the same checks as CI:
# formatting, clippy with warnings as errors, and every test of the workspace.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

if [ -f scripts/setup-torch.sh ] && [ -d crates/nn ]; then
  bash scripts/setup-torch.sh
fi

echo "== cargo fmt --check"
cargo fmt --all --check
echo "== cargo clippy"
cargo clippy --workspace --all-targets --quiet -- -D warnings
echo "== cargo test"
cargo test --workspace
