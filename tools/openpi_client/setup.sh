#!/usr/bin/env bash
# Create (idempotently) a venv with the real openpi client, for
# tools/openpi_client/drive_server.py and make_fixtures.py.
#
#   tools/openpi_client/setup.sh            # prints the venv's python on the last line
#   OPENPI_CLIENT_VENV=/some/dir tools/openpi_client/setup.sh
#
# Env: OPENPI_CLIENT_VENV (default: <repo>/target/openpi-client-venv, git-ignored).
# Versions: requirements.txt beside this script, exact pins (openpi-client 0.1.2, the version
# the fixtures were made with, and numpy 1.26.4, which it requires below 2); Python 3.11 or 3.12.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
venv="${OPENPI_CLIENT_VENV:-$repo/target/openpi-client-venv}"
requirements="$here/requirements.txt"

if [[ -x /root/.pyenv/versions/3.11.7/bin/python ]]; then
    base=/root/.pyenv/versions/3.11.7/bin/python
elif command -v python3.11 >/dev/null 2>&1; then
    base="$(command -v python3.11)"
else
    base="$(command -v python3)"
fi

py="$venv/bin/python"
if [[ ! -x "$py" ]]; then
    echo "creating venv $venv with $base" >&2
    "$base" -m venv "$venv"
fi
pyver="$("$py" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
[[ "$pyver" == 3.11 || "$pyver" == 3.12 ]] \
    || { echo "setup.sh: $venv has Python $pyver; requirements.txt is pinned for 3.11 (3.12 works too)" >&2; exit 1; }
# Exactly the pinned versions; pip does nothing when the venv already holds them.
"$py" -m pip install --quiet --disable-pip-version-check -r "$requirements" >&2
"$py" -m pip check --disable-pip-version-check >&2
"$py" -c 'import openpi_client.websocket_client_policy' >&2
echo "$py"
