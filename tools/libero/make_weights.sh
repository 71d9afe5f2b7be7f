#!/usr/bin/env bash
# Rebuild the committed LIBERO policy from scratch on CPU: scripted demonstrations on
# libero_spatial (tools/libero/collect.py, resumable) and a small π0.5 trained on all of them
# at once with lerobot 0.6.1's own objective (tools/eval/train.py --libero), chunk 50, both
# cameras, the task's language in the prompt.
#
#   tools/libero/make_weights.sh            # weights/libero-spatial-p50
#
# Env: DATA (default /work/data), LIBERO_VENV, REF_VENV, STEPS (default 3000).
# Demonstrations: the 7 tasks the expert solves (expert.SOLVED), initial states 10-29 of each
# (20 per task; evaluation uses states 0-9, see tools/libero/README.md), every other one with
# position noise on the executed action (DART), frames every 4 steps.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$ROOT"
LPY="$(tools/libero/setup.sh "${LIBERO_VENV:-/work/venv/libero}" | tail -1)"
tools/reference/setup.sh >/dev/null
RPY="${REF_VENV:-/work/venv/ref}/bin/python"
DATA="${DATA:-/work/data}/libero_spatial"
TASKS=0,1,2,3,5,7,8
STATES=10-29
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 MUJOCO_GL="${MUJOCO_GL:-egl}"
nice -n 15 "$LPY" tools/libero/collect.py --tasks "$TASKS" --states "$STATES" --out "$DATA" --size 64 --every 4 --noise 0.15
# the words of libero_spatial's instructions beside the state bins (the committed asset)
"$RPY" tools/eval/make_number_tokenizer.py tools/libero/assets/libero_tokenizer.json \
    up black between ramekin it next table center cookie box top wooden cabinet stove
ARCH='{"vlm":{"width":96,"depth":3,"mlp_dim":192,"vocab_size":344},"expert":{"width":64,"depth":3,"mlp_dim":128},"vision":{"hidden_size":48,"intermediate_size":96,"num_hidden_layers":2,"patch_size":16,"image_size":64}}'
nice -n 15 "$RPY" tools/eval/train.py --libero "$DATA" --out weights/libero-spatial-p50 --chunk 50 \
    --steps "${STEPS:-3000}" --batch 32 --lr 1e-3 --warmup 200 --seed 0 --ordinal-init \
    --tokenizer tools/libero/assets/libero_tokenizer.json --tokens 48 --save-every 250 --arch "$ARCH"
