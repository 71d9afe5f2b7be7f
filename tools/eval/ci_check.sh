#!/usr/bin/env bash
# CI's short closed-loop check: the release `vla serve` drives Meta-World push-v3 through the
# real openpi-client for a few episodes (static:1, static:16, autohorizon) with the committed
# checkpoint, and the run must produce its report and succeed at least once at static:1.
#
#   tools/eval/ci_check.sh PATH/TO/vla [MODEL_DIR]
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
VLA="$(cd "$(dirname "$1")" && pwd)/$(basename "$1")"
MODEL="${2:-$ROOT/weights/mw-push-v3}"
OUT="$(mktemp -d)/eval"
VLA="$VLA" MODEL="$MODEL" OUT="$OUT" "$ROOT/tools/eval/run_suite.sh" --short
PY="$(EVAL_PROFILE=client "$ROOT/tools/eval/setup.sh" 2>/dev/null | tail -1)"
"$PY" - "$OUT-short/results.json" <<'PYEOF'
import json, sys
r = json.load(open(sys.argv[1]))
cells = r["cells"]
need = ["push-v3|static:1", "push-v3|static:16", "push-v3|autohorizon"]
missing = [k for k in need if k not in cells or "summary" not in cells[k]]
assert not missing, f"missing cells {missing}"
for k in need:
    eps = cells[k]["episodes_data"]
    assert all(1 <= h <= r["meta"]["chunk"] for e in eps for h in e["horizons"]), k
    assert all(e["chunks"] >= 1 and e["steps"] >= 1 for e in eps), k
s1 = cells["push-v3|static:1"]["summary"]
assert s1["successes"] >= 1, f"static:1 never succeeded: {s1}"
parts = [f"{k.split('|')[1]} {cells[k]['summary']['successes']}/{cells[k]['summary']['episodes']}" for k in need]
print("eval ci_check: OK (" + ", ".join(parts) + ")")
PYEOF
