#!/usr/bin/env bash
# Builds the demo checkpoint committed under weights/demo/: a small random-weight π0.5
# (lerobot 0.6.1 code, tiny widths, real 224×224 / patch-14 image path, three lerobot
# pi05_libero-style cameras, state 8, action 7, chunk 50, 48 token slots), the small
# 576-token test tokenizer, lerobot QUANTILES normalisation stats and a synthetic example
# frame. The actions it predicts are meaningless; it exists so `vla infer` runs out of the box.
#
#   tools/demo/make_demo.sh            # needs the reference venv (tools/reference/setup.sh)
#
# Deterministic: same seed, same lerobot/torch -> same files.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
PY="${REF_PYTHON:-/work/venv/ref/bin/python}"
OUT="$ROOT/weights/demo"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

# 1. Weights + config through the parity-fixture generator (its reference run doubles as a
#    check that lerobot itself runs this checkpoint).
"$PY" "$ROOT/tools/reference/make_parity_fixture.py" \
    --name demo --out "$TMP/fixture" --preset tiny \
    --arch '{"vlm": {"vocab_size": 576}, "vision": {"image_size": 224}}' \
    --cameras 3 --tokens 48 --valid-tokens 20 --chunk 50 \
    --max-action-dim 32 --max-state-dim 32 --steps 10 --capture-steps 2 --seed 5
mkdir -p "$OUT"
cp "$TMP/fixture/checkpoint/config.json" "$TMP/fixture/checkpoint/model.safetensors" "$OUT/"

# 2. Tokenizer (built by tools/preprocess/make_tokenizer.py), normalisation stats and the
#    example frame.
cp "$ROOT/crates/preprocess/tests/fixtures/tokenizer.json" "$OUT/tokenizer.json"
"$PY" "$ROOT/tools/demo/make_demo.py" --out "$OUT" --work "$TMP"
chmod 644 "$OUT"/*
ls -l "$OUT"
