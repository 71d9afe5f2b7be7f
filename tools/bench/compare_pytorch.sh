#!/usr/bin/env bash
# One run, same inputs: `vla bench` (f32 and bf16) and lerobot's PI05Pytorch through
# tools/reference/bench_pytorch.py (float32 and bfloat16), then the ratios and a markdown table.
#
#   tools/bench/compare_pytorch.sh [FIXTURE_DIR] [RUNS]
#
# FIXTURE_DIR holds checkpoint/ and reference.safetensors (default weights/full_random;
# tests/fixtures/tiny_bf16_3cam is a quick smoke test). RUNS defaults to 3 (1 warm-up each).
# Both engines use every core (torch's default thread count, rayon's global pool). The JSON
# of every run is kept in $OUT_DIR (default: a temporary directory, printed at the end).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
FIXTURE="${1:-$ROOT/weights/full_random}"
RUNS="${2:-3}"
PY="${REF_PYTHON:-/work/venv/ref/bin/python}"
OUT_DIR="${OUT_DIR:-$(mktemp -d)}"
mkdir -p "$OUT_DIR"

cargo build --release -q -p vla-cli --manifest-path "$ROOT/Cargo.toml"
VLA="${CARGO_TARGET_DIR:-$ROOT/target}/release/vla"

# REUSE=1 keeps the JSON of runs already in $OUT_DIR (e.g. to redo one failed engine).
for p in f32 bf16; do
    [ "${REUSE:-0}" = 1 ] && [ -s "$OUT_DIR/vla_$p.json" ] && continue
    echo "vla bench --precision $p …" >&2
    "$VLA" bench --model "$FIXTURE/checkpoint" --inputs "$FIXTURE/reference.safetensors" \
        --precision "$p" --runs "$RUNS" --warmup 1 --json > "$OUT_DIR/vla_$p.json"
done
for d in float32 bfloat16; do
    [ "${REUSE:-0}" = 1 ] && [ -s "$OUT_DIR/torch_$d.json" ] && continue
    echo "bench_pytorch.py --dtype $d …" >&2
    "$PY" "$ROOT/tools/reference/bench_pytorch.py" "$FIXTURE" --dtype "$d" --runs "$RUNS" --warmup 1 \
        | tail -n 1 > "$OUT_DIR/torch_$d.json"
done

"$PY" - "$OUT_DIR" "$FIXTURE" <<'PY'
import json, sys
out, fixture = sys.argv[1], sys.argv[2]
v = {p: json.load(open(f"{out}/vla_{p}.json")) for p in ("f32", "bf16")}
t = {d: json.load(open(f"{out}/torch_{d}.json")) for d in ("float32", "bfloat16")}
def chunk_s(r):  # a chunk as lerobot's sample_actions computes it: prefix + denoising, no capture
    lat = r["latency_ms"]
    return (lat["prefix"]["median"] + lat["denoise"]["median"]) / 1e3
rows = [
    ("lerobot PyTorch", "float32", t["float32"]["median_s"], None, None),
    ("lerobot PyTorch", "bfloat16", t["bfloat16"]["median_s"], None, None),
    ("vla (Rust)", "f32", chunk_s(v["f32"]), v["f32"], t["float32"]["median_s"]),
    ("vla (Rust)", "bf16", chunk_s(v["bf16"]), v["bf16"], t["bfloat16"]["median_s"]),
]
print(f"\nfixture: {fixture} · threads: torch {t['float32']['torch_threads']}, vla {v['f32']['threads']}\n")
print("| engine | precision | chunk s (median) | vision s | prefix LM s | denoise s | per step ms | peak RSS GiB | warm load s | vs PyTorch same dtype |")
print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
for name, prec, s, r, ref in rows:
    if r is None:
        print(f"| {name} | {prec} | {s:.2f} | | | | | | | 1.00× |")
        continue
    lat, mem = r["latency_ms"], r["memory_bytes"]
    warm = r["load_ms"]["warm"]
    print(f"| {name} | {prec} | {s:.2f} | {lat['vision']['median']/1e3:.2f} | {lat['prefix_lm']['median']/1e3:.2f} | "
          f"{lat['denoise']['median']/1e3:.2f} | {lat['denoise_step']['median']:.0f} | {mem['peak_rss']/2**30:.2f} | "
          f"{(warm or float('nan'))/1e3:.2f} | {ref/s:.2f}× faster |")
print()
for p in ("f32", "bf16"):
    c = v[p]["capture"]
    work = c.get("work_pct_of_chunk", {}).get("median", float("nan"))
    print(f"vla {p}: capture overhead {c['overhead_pct_of_chunk']['median']:+.3f}% of the chunk "
          f"(paired on/off), capture's own work {work:.3f}% of the chunk, "
          f"horizon decision {v[p]['latency_ms']['horizon']['median']:.3f} ms")
ratios = {
    "vla_f32_vs_torch_f32": t["float32"]["median_s"] / chunk_s(v["f32"]),
    "vla_bf16_vs_torch_bf16": t["bfloat16"]["median_s"] / chunk_s(v["bf16"]),
    "vla_bf16_vs_torch_f32": t["float32"]["median_s"] / chunk_s(v["bf16"]),
}
print(json.dumps({"speedup": ratios}))
PY
echo "raw JSON: $OUT_DIR" >&2
