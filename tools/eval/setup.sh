#!/usr/bin/env bash
# Create (idempotently) the python venv for the closed-loop evaluation (tools/eval/):
# Meta-World 3.1.1 + MuJoCo (headless, Mesa), lerobot 0.6.1 with the pi extra (training
# with PI05Pytorch's own loss), and the real PyPI openpi-client (the harness talks to
# `vla serve` through it).
#
#   tools/eval/setup.sh                 # prints the venv's python on the last line
#   EVAL_VENV=/some/dir tools/eval/setup.sh
#
#   EVAL_PROFILE=client tools/eval/setup.sh   # harness only (no torch/lerobot): what CI needs
#
# Env: EVAL_VENV (default /work/venv/eval), PYTHON (default pyenv's 3.12.1),
#      EVAL_PROFILE (full: + lerobot[pi]==0.6.1 for collect/train; client: metaworld + openpi-client),
#      EVAL_APT=0 to skip the Debian Mesa packages (root + apt needed otherwise).
# Heavy steps run under `nice -n 15` (the machine is shared).
set -euo pipefail
VENV="${EVAL_VENV:-/work/venv/eval}"
PY="${PYTHON:-/root/.pyenv/versions/3.12.1/bin/python}"
[[ -x "$PY" ]] || PY="$(command -v python3.12 || command -v python3)"

# Mesa (llvmpipe) for MuJoCo's offscreen EGL / OSMesa rendering.
if [[ "${EVAL_APT:-1}" != 0 ]] && ! ldconfig -p | grep -q libOSMesa; then
    if command -v apt-get >/dev/null 2>&1; then
        nice -n 15 apt-get update -qq >&2
        DEBIAN_FRONTEND=noninteractive nice -n 15 apt-get install -y -qq \
            libosmesa6 libegl1 libegl-mesa0 libgl1-mesa-dri libglx-mesa0 >&2
    else
        echo "setup.sh: no apt-get; install Mesa's libOSMesa / EGL yourself" >&2
    fi
fi

if [[ ! -x "$VENV/bin/python" ]]; then
    mkdir -p "$(dirname "$VENV")"
    "$PY" -m venv "$VENV"
fi
PROFILE="${EVAL_PROFILE:-full}"
pip=("$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade-strategy only-if-needed)
if [[ "$PROFILE" == client ]]; then
    if ! "$VENV/bin/python" -c 'import importlib.metadata as m, sys, metaworld, mujoco, packaging; sys.exit(m.version("metaworld") != "3.1.1")' 2>/dev/null; then
        nice -n 15 "${pip[@]}" "metaworld==3.1.1" packaging matplotlib >&2
    fi
elif ! "$VENV/bin/python" - <<'PYEOF' 2>/dev/null
import importlib.metadata as m, sys
ok = m.version("lerobot") == "0.6.1" and m.version("metaworld") == "3.1.1"
import lerobot.policies.pi05.modeling_pi05, metaworld, mujoco, packaging, transformers  # noqa
sys.exit(0 if ok else 1)
PYEOF
then
    # gymnasium's mujoco module imports `packaging` without declaring it.
    nice -n 15 "${pip[@]}" "lerobot[pi]==0.6.1" "metaworld==3.1.1" packaging matplotlib >&2
fi
if ! "$VENV/bin/python" -c 'import openpi_client.websocket_client_policy, openpi_client.image_tools, matplotlib' 2>/dev/null; then
    # openpi-client 0.1.2 pins numpy<2 but lerobot 0.6.1 needs numpy 2; the client's own code
    # (msgpack-numpy, websockets, PIL resize) works with numpy 2, so install it without its
    # pins and add what it imports (typing_extensions is imported but undeclared).
    nice -n 15 "${pip[@]}" --no-deps "openpi-client==0.1.2" >&2
    nice -n 15 "${pip[@]}" msgpack websockets dm-tree typing_extensions pillow matplotlib >&2
fi
MUJOCO_GL="${MUJOCO_GL:-egl}" "$VENV/bin/python" -c '
import importlib.metadata as m, metaworld, mujoco, openpi_client.websocket_client_policy, numpy
v = lambda p: m.version(p) if any(d.metadata["Name"] == p for d in m.distributions()) else "-"
print("metaworld", v("metaworld"), "mujoco", mujoco.__version__, "numpy", numpy.__version__, "openpi-client", v("openpi-client"), "lerobot", v("lerobot"), "torch", v("torch"))' >&2
echo "$VENV/bin/python"
