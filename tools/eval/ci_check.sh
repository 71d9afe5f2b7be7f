#!/usr/bin/env bash
# CI's short closed-loop check: the release `vla serve` drives Meta-World push-v3 through the
# real openpi-client for a few episodes (static:1, static:16, autohorizon) with the committed
# checkpoint; checks the replies' horizons, that the client executed exactly them, the
# report files, and that at least one episode succeeded (seeded, so deterministic). A second,
# one-episode run covers the other protocols: synchronous latency (the stalled ticks), the
# probe (every chunk executed whole, compared with the expert) and an intervention cell. A third,
# one-episode run of 40 ticks covers the asynchronous protocol end to end (--async-delay 4: RTC
# prefix and delay sent to `vla serve --rtc-*`, stale rows dropped, the horizon trigger, and
# weighted_average under the threshold trigger).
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
ASYNC="$(dirname "$OUT")/async"
VLA="$VLA" MODEL="$MODEL" OUT="$ASYNC" "$ROOT/tools/eval/run_suite.sh" --tasks push-v3 --episodes 1 \
    --max-steps 40 --async-delay 4 --strategies autohorizon+rtc/horizon-da static:16+weighted_average/threshold:0.5
"$PY" - "$ASYNC/results.json" <<'PYEOF'
import json, sys
r = json.load(open(sys.argv[1]))
p = r["meta"]["chunk"]
for key in ["push-v3|autohorizon+rtc/horizon-da", "push-v3|static:16+weighted_average/threshold:0.5"]:
    (e,) = r["cells"][key]["episodes_data"]
    ch = e["async_chunks"]
    assert len(ch) >= 2 and ch[0]["warm_start"] and not any(c["warm_start"] for c in ch[1:]), key
    # every tick executes one action: from a chunk's queue, or the held pose when it ran dry
    assert sum(c["executed"] + c["late_ticks"] for c in ch) == e["steps"], (key, e["steps"])
    for a, b in zip(ch, ch[1:]):
        assert b["delay"] == b["wall_ticks"] + 4 and b["wall_ticks"] >= 1, b
        assert b["arrival_tick"] - b["request_tick"] == b["delay"], b
        assert b["request_tick"] >= a["arrival_tick"], "one request in flight at a time"
        # index alignment by timestep: the rows that ran during inference are stale
        if a["late_ticks"] == 0:
            assert b["stale"] == b["delay"], b
        else:  # held ticks do not advance the timestep: the robot resumes where it stopped
            assert b["stale"] < b["delay"], b
        assert 1 <= b["horizon"] <= p and b["stale"] + b["executed"] <= p, b
    guided = [c for c in ch[1:] if c["guide_rows"] is not None]
    if "+rtc" in key:
        assert len(guided) == len(ch) - 1, "every RTC request carries the remainder"
        assert all(1 <= c["guide_rows"] <= p and c["guide_delay"] >= 1 for c in guided), guided
        assert all(c["velocity_jump"] is not None and c["velocity_jump"] >= 0 for c in ch[2:]), ch
    else:
        assert not guided, "no guide outside RTC"
        assert all(c["request_index"] >= 0 for c in ch), ch
print("eval ci_check async: OK (" + ", ".join(
    f"{k.split('|')[1]} {len(r['cells'][k]['episodes_data'][0]['async_chunks'])} chunks" for k in r["cells"]) + ")")
PYEOF
grep -q "Asynchronous execution" "$ASYNC/report.md"
