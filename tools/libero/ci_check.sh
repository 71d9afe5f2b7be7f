#!/usr/bin/env bash
# CI's LIBERO check: the pinned venv (tools/libero/setup.sh), the observation tests against
# openpi's conventions (test_observation.py) and against `vla serve` (test_serve.py), and the
# harness's short run (1 task, 1 episode, 40 steps, static:5 and autohorizon) with the committed
# policy, whose records are checked.
#
#   tools/libero/ci_check.sh PATH/TO/vla        (LIBERO_VENV: default target/libero-venv)
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$ROOT"
VLA="$(realpath "${1:?usage: ci_check.sh PATH/TO/vla}")"
export LIBERO_VENV="${LIBERO_VENV:-$ROOT/target/libero-venv}"
PY="$(tools/libero/setup.sh "$LIBERO_VENV" | tail -1)"
export MUJOCO_GL="${MUJOCO_GL:-egl}" OMP_NUM_THREADS=1 VLA
nice -n 15 "$PY" -m pytest tools/libero/test_observation.py tools/libero/test_serve.py -q -p no:cacheprovider
OUT="$(mktemp -d)"
trap 'rm -rf "$OUT"' EXIT
OUT="$OUT/libero" tools/libero/run_suite.sh --short >"$OUT.log" 2>&1 || { cat "$OUT.log"; exit 1; }
"$PY" - "$OUT/libero-short/results.json" <<'PY'
import json, math, sys
res = json.load(open(sys.argv[1]))
cells = res["cells"]
assert sorted(cells) == ["libero_spatial:0|autohorizon", "libero_spatial:0|static:5"], sorted(cells)
for key, cell in cells.items():
    (ep,) = cell["episodes_data"]
    assert ep["error"] is None, (key, ep["error"])
    assert ep["chunks"] >= 1 and 1 <= ep["steps"] <= 40, (key, ep)
    assert all(1 <= h <= res["meta"]["chunk"] for h in ep["horizons"]), (key, ep["horizons"])
    assert math.isfinite(ep["vel_mean"]) and ep["vel_mean"] > 0, (key, ep["vel_mean"])
    if key.endswith("static:5"):
        assert ep["horizons"] == [5] * ep["chunks"], ep["horizons"]
print("libero ci_check: OK:", {k: (c["episodes_data"][0]["steps"], c["episodes_data"][0]["horizons"]) for k, c in cells.items()})
PY
