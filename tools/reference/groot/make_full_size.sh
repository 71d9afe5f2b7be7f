#!/usr/bin/env bash
# The full-size random GR00T N1.5 (2.4 B parameters, f32) and its lerobot 0.5.1 reference:
#   tools/reference/groot/make_full_size.sh [OUT]      (default weights/groot_full_random)
# About 10 GB of RAM and 9 GB of disk: it runs under the big-memory lock /work/bigmem.lock so that
# only one such job runs at a time on the shared machine. Venv: tools/reference/groot/setup.sh.
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
OUT="${1:-weights/groot_full_random}"
PY="${GROOT_PY:-${GROOT_VENV:-/work/venv/groot}/bin/python}"
exec flock /work/bigmem.lock nice -n 5 "$PY" "$HERE/make_full_size.py" --out "$OUT" "${@:2}"
