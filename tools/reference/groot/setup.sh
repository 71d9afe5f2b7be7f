#!/usr/bin/env bash
# Create (idempotently) the python venv with lerobot 0.5.1's GR00T N1.5 reference.
#   tools/reference/groot/setup.sh [VENV]      (default $GROOT_VENV or /work/venv/groot)
#
# lerobot 0.5.1 is the last release with GR00T N1.5 (0.6.0 removed it). Its `groot` extra
# pulls flash-attn, which cannot be built here, so lerobot is installed WITHOUT that extra and
# the extra's other requirements are named by hand: transformers 5.3.0 (what lerobot 0.5.1
# pins), diffusers < 0.36, peft, dm-tree, timm. torch comes from PyPI as lerobot's own
# requirement (torch < 2.11: the 2.11 of the π0.5 venv is outside lerobot 0.5.1's range, so
# this venv has its own). make_groot_fixture.py works around the rest at run time.
set -euo pipefail
VENV="${1:-${GROOT_VENV:-/work/venv/groot}}"
PY="${PYTHON:-/root/.pyenv/versions/3.12.1/bin/python}"
if [ ! -x "$VENV/bin/python" ]; then
    "$PY" -m venv "$VENV"
fi
if "$VENV/bin/python" -c 'import importlib.metadata as m, sys; sys.exit(0 if m.version("lerobot") == "0.5.1" and m.version("transformers") == "5.3.0" else 1)' 2>/dev/null \
   && "$VENV/bin/python" -c 'import diffusers, peft, tree, lerobot.policies.groot.groot_n1' 2>/dev/null; then
    echo "lerobot 0.5.1 (GR00T) already installed in $VENV"
else
    "$VENV/bin/pip" install "lerobot==0.5.1" "transformers==5.3.0" "diffusers<0.36" \
        "peft<1.0.0,>=0.18.0" "dm-tree<1.0.0,>=0.1.8" "timm<1.1.0,>=1.0.0" "safetensors<1.0.0,>=0.4.3"
fi
"$VENV/bin/python" -c 'import lerobot, torch, transformers, diffusers; print("lerobot", lerobot.__version__, "torch", torch.__version__, "transformers", transformers.__version__, "diffusers", diffusers.__version__)'
