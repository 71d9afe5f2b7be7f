#!/usr/bin/env bash
# CI check of the `vla` Python package: builds and installs the wheel (build.sh), then runs
# its pytest suite against the `vla` command line it must equal bit for bit:
#
#   tools/python/ci_check.sh PATH/TO/vla
#
# Env: VLA_PYTHON_VENV, VLA_PYTHON_BASE (see build.sh). pytest's own exit status is this
# script's (5, "no tests collected", fails too).
set -euo pipefail

if [[ $# -ne 1 || ! -x "$1" ]]; then
    echo "usage: $0 PATH/TO/vla   (an executable vla binary: cargo build --release -p vla-cli)" >&2
    exit 2
fi
vla="$(cd "$(dirname "$1")" && pwd)/$(basename "$1")"
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"

py="$("$here/build.sh" | tail -n 1)"
cd "$repo/crates/python"
# -p no:cacheprovider: no .pytest_cache in the checkout.
VLA_BIN="$vla" "$py" -m pytest -p no:cacheprovider -q tests
