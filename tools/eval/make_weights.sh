#!/usr/bin/env bash
# Rebuild the committed Meta-World checkpoints from scratch (scripted demos + training), on CPU.
#
#   tools/eval/make_weights.sh push      # weights/mw-push-v3-s4: 4 stages, 13 500 steps (~70 min on 1 thread)
#   tools/eval/make_weights.sh push-p50  # weights/mw-push-v3-p50: the push policy re-trained for chunk 50
#   tools/eval/make_weights.sh button    # weights/mw-button-press-topdown-v3 (~22 min)
#   tools/eval/make_weights.sh drawer    # weights/mw-drawer-open-v3 (~22 min)
#
# Env: DATA (default /work/data), EVAL_VENV. Deterministic up to torch's CPU kernels: demo
# seeds 0.., fixed training seeds; each checkpoint's train_recipe.json holds the command that
# made it (and train_recipe_stage*.json those of the earlier stages it continues). The
# earlier checkpoints (mw-push-v3 = stage 2, mw-push-v3-s3 = stage 3, and the multi-task
# mw-mt3, whose push and reach stayed under 80 %) are in git history up to commit 5a6d48f.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$ROOT"
PY="$(tools/eval/setup.sh | tail -1)"
DATA="${DATA:-/work/data}"
mkdir -p "$DATA"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 MUJOCO_GL="${MUJOCO_GL:-egl}"
run() { nice -n 15 "$PY" "$@"; }
ARCH='{"vlm":{"width":64,"depth":3,"mlp_dim":128,"vocab_size":328},"expert":{"width":64,"depth":3,"mlp_dim":128},"vision":{"hidden_size":32,"intermediate_size":64,"num_hidden_layers":1}}'
TRAIN=(--tokenizer tools/eval/assets/number_tokenizer.json --tokens 40 --save-every 500 --arch "$ARCH")
demos() { [[ -f "$DATA/$1.npz" ]] || run tools/eval/collect.py --task "$1" --episodes "$2" --out "$DATA/$1.npz"; }
single() {  # task, episodes of demos, output
    demos "$1" "$2"
    run tools/eval/train.py --data "$DATA/$1.npz" --out "$3" --steps 4000 --batch 32 --lr 1e-3 --seed 0 \
        --ordinal-init "${TRAIN[@]}"
}
case "${1:-push}" in
    push)
        demos push-v3 200
        tmp="$(mktemp -d)"
        run tools/eval/train.py --data "$DATA/push-v3.npz" --out "$tmp/s1" --steps 4500 --batch 32 --lr 1e-3 \
            --seed 0 --ordinal-init "${TRAIN[@]}"
        run tools/eval/train.py --data "$DATA/push-v3.npz" --out "$tmp/s2" --init-from "$tmp/s1" --steps 3000 \
            --warmup 100 --batch 32 --lr 4e-4 --seed 1 "${TRAIN[@]}"
        run tools/eval/train.py --data "$DATA/push-v3.npz" --out "$tmp/s3" --init-from "$tmp/s2" --steps 3000 \
            --warmup 100 --batch 64 --lr 3e-4 --seed 2 "${TRAIN[@]}"
        run tools/eval/train.py --data "$DATA/push-v3.npz" --out weights/mw-push-v3-s4 --init-from "$tmp/s3" \
            --steps 3000 --warmup 100 --batch 64 --lr 2e-4 --seed 3 "${TRAIN[@]}"
        for s in 1 2 3; do cp "$tmp/s$s/train_recipe.json" "weights/mw-push-v3-s4/train_recipe_stage$s.json"; done
        ;;
    push-p50)
        demos push-v3 200
        run tools/eval/train.py --data "$DATA/push-v3.npz" --out weights/mw-push-v3-p50 \
            --init-from weights/mw-push-v3-s4 --chunk 50 --steps 3000 --warmup 100 --batch 32 --lr 3e-4 --seed 4 \
            "${TRAIN[@]}"
        ;;
    button) single button-press-topdown-v3 150 weights/mw-button-press-topdown-v3 ;;
    drawer) single drawer-open-v3 120 weights/mw-drawer-open-v3 ;;
    *) echo "usage: $0 push|push-p50|button|drawer" >&2; exit 2 ;;
esac
