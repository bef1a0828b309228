#!/usr/bin/env bash
# The Python package's tests (called by scripts/test.sh): a git-ignored venv `.venv-py` with
# maturin, numpy and pytest, the package installed from crates/python the way a user installs it
# (`pip install ./crates/python`: a release build of the extension), then pytest on its tests.
# `cargo test` runs after this, so crates/python/tests/python_parity.rs finds the venv.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
started=$SECONDS
python=${PYTHON:-python3}
if [ ! -x .venv-py/bin/python ]; then
  "$python" -m venv .venv-py
fi
.venv-py/bin/python -m pip install --quiet --disable-pip-version-check maturin numpy pytest
.venv-py/bin/python -m pip install --quiet --disable-pip-version-check ./crates/python
.venv-py/bin/python -m pytest -q crates/python/tests
echo "== python package: $((SECONDS - started)) s"
