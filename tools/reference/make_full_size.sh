#!/usr/bin/env bash
# Full-size random-weight PI05 checkpoint (gemma_2b + gemma_300m + So400m SigLIP, vocab 257152)
# with lerobot reference outputs, written to weights/full_random/ (gitignored):
#   weights/full_random/checkpoint/{config.json,model.safetensors}   (bf16, 8.3 GB)
#   weights/full_random/reference.safetensors                        (attention of step 2 only)
# Peak RSS measured 20.9 GB, 14.6 min wall on 2 shared cores (sample_actions 33 s) (4.14 B params incl. both unused lm_heads = 16.6 GB in f32; built under bf16
# default dtype without HF weight init, then cast to f32 by lerobot) and
# several minutes on 2 CPU cores. Extra args are passed through, e.g. --capture-steps none.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
PY="${REF_PYTHON:-/work/venv/ref/bin/python}"
exec "$PY" "$ROOT/tools/reference/make_parity_fixture.py" \
    --name full_random --out "$ROOT/weights/full_random" --preset full --dtype bf16 \
    --cameras 3 --masked-slots 2 --tokens 200 --valid-tokens 40 \
    --chunk 50 --max-action-dim 32 --max-state-dim 32 --steps 10 \
    --capture-steps 2 --seed 0 "$@"
