#!/usr/bin/env bash
# Builds the `vla` Python package (crates/python, PyO3 + maturin) and installs it into a venv:
#
#   tools/python/build.sh          # from a fresh checkout; prints the venv's python last
#   .../bin/python -c "import vla; print(vla.__version__)"
#
# Makes (idempotently) the venv with the pinned maturin, numpy and pytest of requirements.txt
# beside this script, builds the release wheel with maturin into target/wheels/ and installs
# it there (replacing an older build of the same version).
#
# Env: VLA_PYTHON_VENV (default <repo>/target/python-venv, git-ignored), VLA_PYTHON_BASE (the
# interpreter the venv is made from; default Python 3.12 from pyenv, else python3.12,
# else python3 — 3.11 or newer: the wheel is abi3-py311).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
venv="${VLA_PYTHON_VENV:-$repo/target/python-venv}"

if [[ -n "${VLA_PYTHON_BASE:-}" ]]; then
    base="$VLA_PYTHON_BASE"
elif [[ -x /root/.pyenv/versions/3.12.1/bin/python ]]; then
    base=/root/.pyenv/versions/3.12.1/bin/python
elif command -v python3.12 >/dev/null 2>&1; then
    base="$(command -v python3.12)"
else
    base="$(command -v python3)"
fi

py="$venv/bin/python"
if [[ ! -x "$py" ]]; then
    echo "creating venv $venv with $base" >&2
    "$base" -m venv "$venv"
fi
"$py" -c 'import sys; assert sys.version_info >= (3, 11), sys.version' \
    || { echo "build.sh: $venv has Python < 3.11; the wheel needs 3.11 or newer" >&2; exit 1; }
# Exactly the pinned versions; pip does nothing when the venv already holds them.
"$py" -m pip install --quiet --disable-pip-version-check -r "$here/requirements.txt" >&2

wheels="${CARGO_TARGET_DIR:-$repo/target}/wheels"
rm -f "$wheels"/vla-*.whl
# --locked: the workspace's Cargo.lock, as CI builds it. maturin turns on the crate's
# `extension-module` feature (pyproject.toml) and names the interpreter for PyO3.
"$venv/bin/maturin" build --release --locked --quiet \
    --manifest-path "$repo/crates/python/Cargo.toml" \
    --interpreter "$py" --out "$wheels" >&2
wheel="$(ls "$wheels"/vla-*.whl)"
"$py" -m pip install --quiet --disable-pip-version-check --force-reinstall --no-deps "$wheel" >&2
"$py" -c 'import vla; print("vla", vla.__version__, "from", vla.__file__)' >&2
echo "$py"
