#!/usr/bin/env bash
# Create (idempotently) the python venv with the lerobot reference implementation.
#   tools/reference/setup.sh [VENV]      (default /work/venv/ref)
set -euo pipefail
VENV="${1:-${REF_VENV:-/work/venv/ref}}"
PY="${PYTHON:-/root/.pyenv/versions/3.12.1/bin/python}"
if [ ! -x "$VENV/bin/python" ]; then
    "$PY" -m venv "$VENV"
fi
if "$VENV/bin/python" -c 'import importlib.metadata as m, sys; sys.exit(0 if m.version("lerobot") == "0.6.1" else 1)' 2>/dev/null \
   && "$VENV/bin/python" -c 'import transformers, safetensors, lerobot.policies.pi05.modeling_pi05' 2>/dev/null; then
    echo "lerobot 0.6.1 already installed in $VENV"
else
    "$VENV/bin/pip" install "lerobot[pi]==0.6.1"
fi
"$VENV/bin/python" -c 'import lerobot, torch, transformers; print("lerobot", lerobot.__version__, "torch", torch.__version__, "transformers", transformers.__version__)'
