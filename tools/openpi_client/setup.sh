#!/usr/bin/env bash
# Create (idempotently) a venv with the real openpi client, for
# tools/openpi_client/drive_server.py and make_fixtures.py.
#
#   tools/openpi_client/setup.sh            # prints the venv's python on the last line
#   OPENPI_CLIENT_VENV=/some/dir tools/openpi_client/setup.sh
#
# Env: OPENPI_CLIENT_VENV (default: <repo>/target/openpi-client-venv, git-ignored),
#      OPENPI_CLIENT_SPEC (default: openpi-client==0.1.2, the version the fixtures were made with).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
venv="${OPENPI_CLIENT_VENV:-$repo/target/openpi-client-venv}"
spec="${OPENPI_CLIENT_SPEC:-openpi-client==0.1.2}"

if [[ -x /root/.pyenv/versions/3.11.7/bin/python ]]; then
    base=/root/.pyenv/versions/3.11.7/bin/python
elif command -v python3.11 >/dev/null 2>&1; then
    base="$(command -v python3.11)"
else
    base="$(command -v python3)"
fi

py="$venv/bin/python"
if [[ -x "$py" ]] && "$py" -c 'import openpi_client.websocket_client_policy, numpy' >/dev/null 2>&1; then
    echo "openpi-client already installed in $venv" >&2
else
    if [[ ! -x "$py" ]]; then
        echo "creating venv $venv with $base" >&2
        "$base" -m venv "$venv"
    fi
    # openpi-client pins numpy<2 itself; --upgrade-strategy keeps reruns cheap.
    # openpi-client 0.1.2 imports typing_extensions without declaring it: install it too.
    "$py" -m pip install --quiet --disable-pip-version-check --upgrade-strategy only-if-needed "$spec" typing_extensions >&2
    "$py" -c 'import openpi_client.websocket_client_policy' >&2
fi
echo "$py"
