#!/usr/bin/env bash
# The full-size speed and parity figures: tools/reference/groot/bench_full.sh [DIR]
# `vla bench` (1 warm-up + 3 runs) and lerobot 0.5.1 (bench_pytorch.py, 3 runs), f32 then bf16,
# one after another in one hold of the big-memory lock (each loads ~10 GB). Build vla first:
#   cargo build --release -p vla-cli
set -u
# Take the big-memory lock (and nice) once for the whole sequence.
if [ -z "${GROOT_BENCH_LOCKED:-}" ]; then
  GROOT_BENCH_LOCKED=1 exec flock /work/bigmem.lock nice -n 5 "$0" "$@"
fi
cd "$(git -C "$(dirname "$0")" rev-parse --show-toplevel)"
D="${1:-weights/groot_full_random}"
VLA="${CARGO_TARGET_DIR:-target}/release/vla"
PY="${GROOT_PY:-${GROOT_VENV:-/work/venv/groot}/bin/python}"
echo "== start $(date -u +%T) load: $(cat /proc/loadavg)"
lscpu | grep -E "Model name|^CPU\(s\)"
echo "flags: $(grep -o -w -E 'avx2|avx512[a-z_0-9]*|amx[a-z_0-9]*|avx_vnni' /proc/cpuinfo | sort -u | tr '\n' ' ')"
# The engine first (minutes), then lerobot: its bf16 autocast is slow on CPUs without bf16
# arithmetic, so it runs last and under a time limit (TORCH_LIMIT seconds, default 1200); each
# run's time is printed as it ends, so a cut-off run still leaves the ones before it.
for p in f32 bf16; do
  echo "== vla $p $(date -u +%T) load: $(cat /proc/loadavg)"
  /usr/bin/time -f "wall %e s, maxrss %M KiB" "$VLA" bench --model "$D" --inputs "$D/reference.safetensors" \
    --eagle-config "$D/eagle/config.json" --precision $p --runs 3 --warmup 1 --no-warm-load
done
for p in f32 bf16; do
  echo "== pytorch $p $(date -u +%T) load: $(cat /proc/loadavg)"
  /usr/bin/time -f "wall %e s, maxrss %M KiB" timeout "${TORCH_LIMIT:-1200}" "$PY" -u tools/reference/groot/bench_pytorch.py "$D" --precision $p --runs 3 2>&1 \
    | grep --line-buffered -v -E "Warning|warnings.warn|^Tune|GROOT|Cache dir|Total number"
done
echo "== end $(date -u +%T) load: $(cat /proc/loadavg)"
