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
# Env: EVAL_VENV (default /work/venv/eval), PYTHON (default pyenv's 3.12.1; must be 3.12),
#      EVAL_PROFILE (full: + lerobot[pi]==0.6.1 for collect/train; client: metaworld + openpi-client),
#      EVAL_APT=0 to skip the Debian Mesa packages (root + apt needed otherwise).
# Versions: exact pins in constraints-client.txt / constraints-full.txt beside this script.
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
# The pins (constraints-*.txt beside this script) are for Python 3.12.
pyver="$("$VENV/bin/python" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
[[ "$pyver" == 3.12 ]] || { echo "setup.sh: $VENV has Python $pyver; the pinned versions need 3.12 (set PYTHON, or another EVAL_VENV)" >&2; exit 1; }
PROFILE="${EVAL_PROFILE:-full}"
# run_suite.sh asks for the client profile, by default in the same venv as the full one: a
# venv that already holds lerobot keeps the full profile's pins (numpy 2, see below) rather
# than have the client's numpy 1.26 break lerobot.
if [[ "$PROFILE" == client ]] && "$VENV/bin/python" -c 'import importlib.metadata as m; m.version("lerobot")' 2>/dev/null; then
    echo "setup.sh: $VENV holds lerobot (the full profile); keeping its pins" >&2
    PROFILE=full
fi
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
# Every package comes from the profile's constraints file (exact versions, and why numpy is
# where it is); pip does nothing when the venv already holds them.
pip=("$VENV/bin/python" -m pip install --quiet --disable-pip-version-check)
case "$PROFILE" in
client)
    # openpi-client with its own requirements (numpy<2 holds here); typing_extensions is
    # imported by it but undeclared; gymnasium's mujoco module imports `packaging` without
    # declaring it.
    nice -n 15 "${pip[@]}" -c "$HERE/constraints-client.txt" \
        "metaworld==3.1.1" "openpi-client==0.1.2" packaging matplotlib typing_extensions >&2
    "$VENV/bin/python" -m pip check --disable-pip-version-check >&2
    ;;
full)
    C="$HERE/constraints-full.txt"
    nice -n 15 "${pip[@]}" -c "$C" "lerobot[pi]==0.6.1" "metaworld==3.1.1" packaging matplotlib >&2
    # openpi-client 0.1.2 declares numpy<2, lerobot 0.6.1 needs numpy>=2: no numpy satisfies
    # both, so the client comes without its requirements, and what it imports is added from
    # the same pins (see constraints-full.txt).
    nice -n 15 "${pip[@]}" -c "$C" --no-deps "openpi-client==0.1.2" >&2
    nice -n 15 "${pip[@]}" -c "$C" msgpack websockets dm-tree typing_extensions pillow >&2
    ;;
*)
    echo "setup.sh: EVAL_PROFILE is full or client, not $PROFILE" >&2
    exit 1
    ;;
esac
MUJOCO_GL="${MUJOCO_GL:-egl}" "$VENV/bin/python" -c '
import importlib.metadata as m, metaworld, mujoco, openpi_client.websocket_client_policy, numpy
v = lambda p: m.version(p) if any(d.metadata["Name"] == p for d in m.distributions()) else "-"
print("metaworld", v("metaworld"), "mujoco", mujoco.__version__, "numpy", numpy.__version__, "openpi-client", v("openpi-client"), "lerobot", v("lerobot"), "torch", v("torch"))' >&2
echo "$VENV/bin/python"
