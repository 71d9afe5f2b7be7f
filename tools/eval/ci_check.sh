#!/usr/bin/env bash
# CI's short closed-loop check: the release `vla serve` drives Meta-World push-v3 through the
# real openpi-client for a few episodes (static:1, static:16, autohorizon) with the committed
# checkpoint; checks the replies' horizons, that the client executed exactly them, the
# report files, and that at least one episode succeeded (seeded, so deterministic). A second,
# one-episode run covers the other protocols: synchronous latency (the stalled ticks), the
# probe (every chunk executed whole, compared with the expert) and an intervention cell.
#
#   tools/eval/ci_check.sh PATH/TO/vla [MODEL_DIR]
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
VLA="$(cd "$(dirname "$1")" && pwd)/$(basename "$1")"
MODEL="${2:-$ROOT/weights/mw-push-v3-s4}"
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
import math
for e in cells["push-v3|static:1"]["episodes_data"]:
    assert e["chunks"] == e["steps"] and set(e["horizons"]) == {1}, e
for e in cells["push-v3|static:16"]["episodes_data"]:
    assert e["chunks"] == math.ceil(e["steps"] / 16) and set(e["horizons"]) == {16}, e
# Seeds are fixed (env positions and server noise), so this is deterministic for a given
# binary + checkpoint; it checks the policy really drives the arm, not a success rate.
total = sum(cells[k]["summary"]["successes"] for k in need)
assert total >= 1, "no episode succeeded in any cell"
parts = [f"{k.split('|')[1]} {cells[k]['summary']['successes']}/{cells[k]['summary']['episodes']}" for k in need]
print("eval ci_check: OK (" + ", ".join(parts) + ")")
PYEOF
PROTO="$(dirname "$OUT")/protocols"
VLA="$VLA" MODEL="$MODEL" OUT="$PROTO" "$ROOT/tools/eval/run_suite.sh" --tasks push-v3 --episodes 1 \
    --max-steps 60 --latency 4 --probe --strategies autohorizon static:4@var-l:0.5
"$PY" - "$PROTO/results.json" <<'PYEOF'
import json, sys
r = json.load(open(sys.argv[1]))
p = r["meta"]["chunk"]
for key in ["push-v3|autohorizon", "push-v3|static:4@var-l:0.5"]:
    (e,) = r["cells"][key]["episodes_data"]
    # every chunk request stalled the arm 4 ticks (the last may have been cut by the budget)
    assert 4 * (e["chunks"] - 1) < e["stall_ticks"] <= 4 * e["chunks"], e
    assert len(e["probe"]) == e["chunks"] and len(e["hand_object_m"]) == e["chunks"], e
    executed = sum(len(pr["err"]) for pr in e["probe"])
    assert executed + e["stall_ticks"] == e["steps"], e
    assert all(len(pr["err"]) == p for pr in e["probe"][:-1]), "probe chunks are executed whole"
    assert all(x >= 0 for pr in e["probe"] for x in pr["err"]), e
print("eval ci_check protocols: OK")
PYEOF
grep -q "Probe: does the horizon" "$PROTO/report.md"
test -s "$OUT-short/report.md" && test -s "$OUT-short/static_curve.png" && test -s "$OUT-short/horizons.png"
