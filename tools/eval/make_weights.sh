#!/usr/bin/env bash
# Rebuild the committed Meta-World checkpoints from scratch (demos + training), on CPU.
#
#   tools/eval/make_weights.sh push        # weights/mw-push-v3  (~5 min demos + ~32 min training on 1 thread)
#   tools/eval/make_weights.sh mt3         # weights/mw-mt3 (push-v3, reach-v3, drawer-open-v3 in one model)
#
# Env: DATA (default /work/data), EVAL_VENV. Deterministic up to torch's CPU kernels:
# demo seeds 0.., training seed 0; the recipe actually used is in each checkpoint's
# train_recipe.json (its "command" field).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$ROOT"
PY="$(tools/eval/setup.sh | tail -1)"
DATA="${DATA:-/work/data}"
mkdir -p "$DATA"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 MUJOCO_GL="${MUJOCO_GL:-egl}"
run() { nice -n 15 "$PY" "$@"; }
ARCH='{"vlm":{"width":64,"depth":3,"mlp_dim":128,"vocab_size":328},"expert":{"width":64,"depth":3,"mlp_dim":128},"vision":{"hidden_size":32,"intermediate_size":64,"num_hidden_layers":1}}'
TRAIN=(--tokenizer tools/eval/assets/number_tokenizer.json --ordinal-init --tokens 40 --batch 32 --lr 1e-3 --seed 0 --save-every 500 --arch "$ARCH")
demos() { [[ -f "$DATA/$1.npz" ]] || run tools/eval/collect.py --task "$1" --episodes "$2" --out "$DATA/$1.npz"; }
case "${1:-push}" in
    push)
        demos push-v3 200
        # stage 1 (4500 steps from the ordinal init), stage 2 (3000 more at lr 4e-4, seed 1)
        stage1="$(mktemp -d)"
        run tools/eval/train.py --data "$DATA/push-v3.npz" --out "$stage1" --steps 4500 --max-minutes 30 "${TRAIN[@]}"
        run tools/eval/train.py --data "$DATA/push-v3.npz" --out weights/mw-push-v3 --init-from "$stage1" \
            --steps 3000 --warmup 100 --max-minutes 18 "${TRAIN[@]}" --lr 4e-4 --seed 1
        cp "$stage1/train_recipe.json" weights/mw-push-v3/train_recipe_stage1.json
        ;;
    mt3)
        demos push-v3 200; demos reach-v3 120; demos drawer-open-v3 120
        run tools/eval/train.py --data "$DATA/push-v3.npz" "$DATA/reach-v3.npz" "$DATA/drawer-open-v3.npz" \
            --out weights/mw-mt3 --steps 5000 --max-minutes 38 "${TRAIN[@]}"
        ;;
    *) echo "usage: $0 push|mt3" >&2; exit 2 ;;
esac
