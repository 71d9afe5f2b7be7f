#!/usr/bin/env bash
# `vla bench` in f32 and bf16 at every kernel level this machine has, capped with VLA_CPU, in
# one run: per level the kernels named, the chunk times and the bf16 / f32 ratio.
#
#   [ROUNDS=N] tools/bench/cpu_levels.sh [FIXTURE_DIR] [RUNS] [LEVELS…]
#
# FIXTURE_DIR holds checkpoint/ and reference.safetensors (default weights/full_random);
# RUNS defaults to 3 (after 1 warm-up); LEVELS default to scalar avx2 avx512 avx512bf16 amx.
# ROUNDS (default 1) repeats the whole sweep, f32 and bf16 alternating, so that a machine
# whose speed drifts (a shared one) spreads its drift over both; the table pools every
# round's runs: the median and the fastest run of each, and bf16 / f32 of both.
# A cap above what the CPU has runs the highest level it has (the kernel names say which).
# These are paths capped on one machine, not other CPUs: the `gemm` crate's packed kernels
# (the prefix and vision products in f32, and in bf16 without AMX) follow the CPU, not the cap.
# JSON of every run is kept in $OUT_DIR (default: a temporary directory).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
FIXTURE="${1:-$ROOT/weights/full_random}"
RUNS="${2:-3}"
shift $(( $# > 2 ? 2 : $# ))
LEVELS=("$@")
[ ${#LEVELS[@]} -gt 0 ] || LEVELS=(scalar avx2 avx512 avx512bf16 amx)
OUT_DIR="${OUT_DIR:-$(mktemp -d)}"
mkdir -p "$OUT_DIR"

cargo build --release -q -p vla-cli --manifest-path "$ROOT/Cargo.toml"
VLA="${CARGO_TARGET_DIR:-$ROOT/target}/release/vla"

for round in $(seq 1 "${ROUNDS:-1}"); do
    for level in "${LEVELS[@]}"; do
        for p in f32 bf16; do
            echo "round $round: VLA_CPU=$level vla bench --precision $p …" >&2
            VLA_CPU="$level" "$VLA" bench --model "$FIXTURE/checkpoint" \
                --inputs "$FIXTURE/reference.safetensors" --precision "$p" --runs "$RUNS" \
                --warmup 1 --no-warm-load --json > "$OUT_DIR/vla_${level}_${p}_$round.json"
        done
    done
done

python3 - "$OUT_DIR" "$FIXTURE" "${ROUNDS:-1}" "${LEVELS[@]}" <<'PY'
import json, statistics, sys
out, fixture, rounds, levels = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4:]
def runs(level, p):
    """Every run's (chunk, prefix, denoise) in ms, pooled over the rounds; a chunk is prefix +
    denoising without capture, as compare_pytorch.sh counts it. And the kernel named."""
    rows, kernel = [], None
    for r in range(1, rounds + 1):
        j = json.load(open(f"{out}/vla_{level}_{p}_{r}.json"))
        kernel, lat = j["kernel"], j["latency_ms"]
        for pre, den in zip(lat["prefix"]["samples"], lat["denoise"]["samples"]):
            rows.append((pre + den, pre, den))
    return rows, kernel
med = lambda rows, i: statistics.median(r[i] for r in rows)
print(f"\nfixture: {fixture} · {rounds} round(s)\n")
print("| VLA_CPU | f32 kernel | bf16 kernel | f32 chunk ms (median / fastest) | bf16 chunk ms (median / fastest) | bf16 / f32 (median / fastest) | f32 prefix / denoise ms | bf16 prefix / denoise ms |")
print("|---|---|---|---:|---:|---:|---:|---:|")
for level in levels:
    (f, fk), (b, bk) = runs(level, "f32"), runs(level, "bf16")
    fm, bm = med(f, 0), med(b, 0)
    ff, bf = min(r[0] for r in f), min(r[0] for r in b)
    print(f"| {level} | {fk} | {bk} | {fm:.0f} / {ff:.0f} | {bm:.0f} / {bf:.0f} | "
          f"{bm / fm:.2f} / {bf / ff:.2f} | {med(f, 1):.0f} / {med(f, 2):.0f} | {med(b, 1):.0f} / {med(b, 2):.0f} |")
PY
echo "raw JSON: $OUT_DIR" >&2
