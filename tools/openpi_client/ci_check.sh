#!/usr/bin/env bash
# End-to-end check of `vla serve` with the REAL openpi client (PyPI openpi-client):
#
#   tools/openpi_client/ci_check.sh PATH/TO/vla
#
# Builds nothing. Starts `vla serve` (tiny checkpoint + test tokenizer) on a free loopback
# port, waits for /healthz, computes the expected first two chunks with `vla infer --json`
# (same observation, seeds S and S+1), then with the real client:
#   1. metadata, reply keys/shapes/dtypes, actions == vla infer (atol 1e-6) and the same
#      execution_horizon, a broker that executes `execution_horizon` actions per chunk,
#      error surfacing (RuntimeError with a one-line reason) and the connection still served;
#   2. a load test: 4 clients x 10 requests at once, latency percentiles, every request
#      answered once, distinct noise seeds, one reply per client re-computed by vla infer;
# then stops the server with SIGTERM (it must exit 0). Exit status non-zero on any failure.
#
# Needs only python3 and the package registry (setup.sh makes the venv, idempotently).
# Env: SEED (default 7), LOAD (default 4x10), OPENPI_CLIENT_VENV (see setup.sh).
set -euo pipefail

if [[ $# -ne 1 || ! -x "$1" ]]; then
    echo "usage: $0 PATH/TO/vla   (an executable vla binary)" >&2
    exit 2
fi
vla="$(cd "$(dirname "$1")" && pwd)/$(basename "$1")"
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
model="$repo/tests/fixtures/tiny_f32_1cam/checkpoint"
tok="$repo/crates/preprocess/tests/fixtures/tokenizer.json"
seed="${SEED:-7}"
load="${LOAD:-4x10}"
# All token ids of this prompt are < 512, the tiny checkpoint's vocabulary (the test
# tokenizer has 576 entries; ids >= 512 are refused by the model with a one-line reason).
prompt="pick up the bowl"

t_start=$SECONDS
work="$(mktemp -d "${TMPDIR:-/tmp}/vla-ci-check.XXXXXX")"
server_pid=""
cleanup() {
    if [[ -n "$server_pid" ]] && kill -0 "$server_pid" 2>/dev/null; then
        kill -KILL "$server_pid" 2>/dev/null || true
        wait "$server_pid" 2>/dev/null || true
    fi
    rm -rf "$work"
}
trap cleanup EXIT
fail() {
    echo "ci_check: FAIL $*" >&2
    if [[ -s "$work/serve.log" ]]; then
        echo "---- vla serve stderr (last 20 lines) ----" >&2
        tail -n 20 "$work/serve.log" >&2
    fi
    exit 1
}
step() { echo "ci_check: [$((SECONDS - t_start))s] $*" >&2; }

py="$("$here/setup.sh" | tail -n 1)" || fail "setup.sh could not make the openpi-client venv"
step "openpi-client venv: $py"

"$vla" serve --model "$model" --tokenizer "$tok" --host 127.0.0.1 --port 0 --seed "$seed" \
    --strategy autohorizon 2>"$work/serve.log" &
server_pid=$!
port=""
for _ in $(seq 1200); do
    port="$(sed -n 's|^listening on ws://127\.0\.0\.1:\([0-9][0-9]*\)$|\1|p' "$work/serve.log")"
    [[ -n "$port" ]] && break
    kill -0 "$server_pid" 2>/dev/null || fail "vla serve exited before listening"
    sleep 0.1
done
[[ -n "$port" ]] || fail "vla serve printed no 'listening on ws://127.0.0.1:PORT' within 120 s"
"$py" - "$port" <<'EOF' || fail "/healthz did not answer 200 OK"
import sys, time, urllib.request
for _ in range(100):
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{sys.argv[1]}/healthz", timeout=2) as r:
            if r.status == 200 and r.read() == b"OK\n":
                sys.exit(0)
    except OSError:
        pass
    time.sleep(0.1)
sys.exit(1)
EOF
step "vla serve (pid $server_pid) listening on 127.0.0.1:$port, /healthz OK"

drive=("$py" "$here/drive_server.py" --host 127.0.0.1 --port "$port" --prompt "$prompt" --seed 0)
"${drive[@]}" --write-obs "$work/obs" >/dev/null || fail "could not write the observation"
state="$(cat "$work/obs/state.txt")"
infer=("$vla" infer --model "$model" --tokenizer "$tok" --strategy autohorizon)
for s in "$seed" "$((seed + 1))"; do
    "${infer[@]}" --image "$work/obs/frame.png" --prompt "$prompt" --state "$state" --seed "$s" --json \
        >"$work/expect-$s.json" 2>"$work/infer-$s.log" || fail "vla infer --seed $s: $(tail -n 1 "$work/infer-$s.log")"
done
step "vla infer --json for seeds $seed and $((seed + 1))"

"${drive[@]}" --obs-npz "$work/obs/obs.npz" --steps 30 --atol 1e-6 --check-errors \
    --expect-actions "$work/expect-$seed.json" --expect-actions "$work/expect-$((seed + 1)).json" \
    || fail "real-client run against vla serve"
step "real client: metadata, replies, parity with vla infer, broker, errors"

verify="$(printf '%q ' "${infer[@]}")"
"${drive[@]}" --load "$load" --verify-cmd "$verify" --atol 1e-6 --work-dir "$work/verify" \
    || fail "load test $load"
step "load test $load"

kill -TERM "$server_pid"
rc=0
wait "$server_pid" || rc=$?
server_pid=""
[[ $rc -eq 0 ]] || fail "vla serve exited with status $rc after SIGTERM (want 0)"
grep -q "^vla serve: stopped after" "$work/serve.log" || fail "vla serve did not report a clean stop"
step "vla serve stopped cleanly on SIGTERM"
echo "ci_check: OK ($((SECONDS - t_start)) s)"
