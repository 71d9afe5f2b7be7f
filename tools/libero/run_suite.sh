#!/usr/bin/env bash
# One command for the LIBERO closed loop: installs the venv (tools/libero/setup.sh), then runs
# tools/libero/harness.py against `vla serve` and writes OUT/results.json, OUT/report.md and
# the plots.
#
#   tools/libero/run_suite.sh                    # weights/libero-spatial-p50, its 7 tasks, states 0-9
#   tools/libero/run_suite.sh --short            # CI size: 1 task, 1 episode, 40 steps, 2 strategies
#   MODEL=DIR OUT=/tmp/r tools/libero/run_suite.sh --tasks 0-9 --states 0-49 --strategies static:5
#
# Env: VLA (default /work/bin/vla, else target/release/vla), MODEL (default
# weights/libero-spatial-p50), OUT (default target/libero), LIBERO_VENV. Extra arguments go to
# harness.py. Runs under nice -n 15 with one BLAS/OpenMP thread.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$ROOT"
PY="$(tools/libero/setup.sh "${LIBERO_VENV:-/work/venv/libero}" | tail -1)"
VLA="${VLA:-}"
if [[ -z "$VLA" ]]; then
    if [[ -x /work/bin/vla ]]; then VLA=/work/bin/vla; else VLA="$ROOT/target/release/vla"; fi
fi
[[ -x "$VLA" ]] || { echo "run_suite: no vla binary at $VLA (cargo build --release -p vla-cli, or VLA=...)" >&2; exit 1; }
MODEL="${MODEL:-weights/libero-spatial-p50}"
OUT="${OUT:-target/libero}"
args=(--tasks 0,1,2,3,5,7,8 --states 0-9)
if [[ "${1:-}" == --short ]]; then
    shift
    args=(--tasks 0 --states 0 --max-steps 40 --strategies static:5 autohorizon)
    OUT="${OUT%/}-short"
fi
# The policy trained here saw frames letterboxed to its 64 px by openpi-client (collect.py);
# a published checkpoint gets openpi's 224-px frames.
[[ "$MODEL" == weights/libero-spatial-p50 ]] && args+=(--client-resize)
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MUJOCO_GL="${MUJOCO_GL:-egl}"
exec nice -n 15 "$PY" tools/libero/harness.py --model "$MODEL" --vla "$VLA" --out "$OUT" "${args[@]}" "$@"
