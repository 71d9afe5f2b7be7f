#!/usr/bin/env bash
# One command for the closed-loop suite: installs the venv (tools/eval/setup.sh), then runs the
# harness over every strategy and writes OUT/results.json, OUT/report.md, OUT/static_curve.png,
# OUT/horizons.png.
#
#   tools/eval/run_suite.sh                       # full: 50 episodes per cell, committed checkpoints
#   tools/eval/run_suite.sh --short               # CI-sized: 3 episodes, 3 strategies, 1 task
#   VLA=target/release/vla OUT=/tmp/res tools/eval/run_suite.sh --episodes 10 --tasks push-v3
#
# Env: VLA (default /work/bin/vla, else target/release/vla), OUT (default target/eval, git-ignored),
#      MODEL (default weights/mw-push-v3-s4), EVAL_VENV, EVAL_PROFILE (default client: the suite
#      needs no torch). Extra arguments go to harness.py (--tasks, --strategies, --episodes,
#      --max-steps, --resume, ...). Runs under nice -n 15 with one BLAS/OpenMP thread.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$ROOT"
PY="$(EVAL_PROFILE="${EVAL_PROFILE:-client}" tools/eval/setup.sh | tail -1)"
VLA="${VLA:-}"
if [[ -z "$VLA" ]]; then
    if [[ -x /work/bin/vla ]]; then VLA=/work/bin/vla; else VLA="$ROOT/target/release/vla"; fi
fi
[[ -x "$VLA" ]] || { echo "run_suite: no vla binary at $VLA (cargo build --release -p vla-cli, or VLA=...)" >&2; exit 1; }
MODEL="${MODEL:-weights/mw-push-v3-s4}"
OUT="${OUT:-target/eval}"
args=()
if [[ "${1:-}" == --short ]]; then
    shift
    args=(--tasks push-v3 --episodes 3 --max-steps 120 --strategies static:1 static:16 autohorizon)
    OUT="${OUT%/}-short"
fi
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MUJOCO_GL="${MUJOCO_GL:-egl}"
exec nice -n 15 "$PY" tools/eval/harness.py --model "$MODEL" --vla "$VLA" --out "$OUT" "${args[@]}" "$@"
