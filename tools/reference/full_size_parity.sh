#!/usr/bin/env bash
# Full-size parity: the Rust engine (f32 path) on weights/full_random — the random bf16
# gemma_2b + gemma_300m + So400m checkpoint that make_full_size.sh builds with lerobot's
# reference outputs (3 camera slots, one masked; 200 token slots, 40 valid; chunk 50; 10 steps;
# attention of step 2) — compared with those outputs. Prints max |Δ| of actions and attention.
#
#   tools/reference/make_full_size.sh          # once: ~15 min, ~21 GB peak
#   tools/reference/full_size_parity.sh        # builds vla --release, runs, compares
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
PY="${REF_PYTHON:-/work/venv/ref/bin/python}"
FULL="${FULL_DIR:-$ROOT/weights/full_random}"
OUT="$(mktemp -d)"
trap 'rm -rf "$OUT"' EXIT

cargo build --release -q -p vla-cli --manifest-path "$ROOT/Cargo.toml"
VLA="${CARGO_TARGET_DIR:-$ROOT/target}/release/vla"
/usr/bin/time -v "$VLA" infer --model "$FULL/checkpoint" --inputs "$FULL/reference.safetensors" \
    --precision "${PRECISION:-f32}" --capture-steps 2 --dump-attention "$OUT/attention.safetensors" \
    --json > "$OUT/out.json" 2> "$OUT/time.txt" || { cat "$OUT/time.txt"; exit 1; }
grep -E "Maximum resident|Elapsed" "$OUT/time.txt"
"$PY" - "$FULL/reference.safetensors" "$OUT" <<'PY'
import json, sys
import numpy as np
from safetensors.numpy import load_file
ref = load_file(sys.argv[1])
out = json.load(open(f"{sys.argv[2]}/out.json"))
att = load_file(f"{sys.argv[2]}/attention.safetensors")["attention"]
actions = np.asarray(out["actions"], dtype=np.float32)
d_act = np.abs(actions - ref["actions"][0]).max()
d_att = np.abs(att - ref["attention"]).max()
print(json.dumps({"actions_max_abs_diff": float(d_act), "attention_max_abs_diff": float(d_att),
                  "attention_shape": list(att.shape), "timings_ms": out.get("timings_ms"),
                  "horizon": out.get("horizon")}))
PY
