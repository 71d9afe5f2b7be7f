#!/usr/bin/env bash
# One run, same inputs: `vla bench` (f32 and bf16) and lerobot's PI05Pytorch through
# tools/reference/bench_pytorch.py (float32 and bfloat16), then the ratios and a markdown table.
#
#   tools/bench/compare_pytorch.sh [FIXTURE_DIR] [RUNS]
#
# FIXTURE_DIR holds checkpoint/ and reference.safetensors (default weights/full_random;
# tests/fixtures/tiny_bf16_3cam is a quick smoke test). RUNS defaults to 3, after WARMUP
# (default 1) warm-up runs per engine and precision.
# Both engines use every core (torch's default thread count, rayon's global pool). The JSON
# of every run is kept in $OUT_DIR (default: a temporary directory, printed at the end).
#
# VLA_CPU=scalar|avx2|avx512|avx512bf16|amx compares one CPU class: it caps vla's kernels and,
# so that both engines stand on the same instructions, PyTorch's too — ATen's vectorised ops
# (ATEN_CPU_CAPABILITY), oneDNN (ONEDNN_MAX_CPU_ISA, its bf16 GEMMs) and MKL
# (MKL_ENABLE_INSTRUCTIONS, its f32 GEMMs); any of the three already set is kept. A cap
# only lowers: above what the CPU has, each runs the best it has (the table names what ran).
# Below avx2 the cap does not reach the `gemm` crate's packed kernels (vla's many-row
# products there), which follow the CPU.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
FIXTURE="${1:-$ROOT/weights/full_random}"
RUNS="${2:-3}"
WARMUP="${WARMUP:-1}"
PY="${REF_PYTHON:-/work/venv/ref/bin/python}"
OUT_DIR="${OUT_DIR:-$(mktemp -d)}"
mkdir -p "$OUT_DIR"

# PyTorch's caps for the class VLA_CPU names (see the header).
if [ -n "${VLA_CPU:-}" ]; then
    case "$VLA_CPU" in
        scalar) caps=(default SSE41 SSE4_2) ;;
        avx2) caps=(avx2 AVX2 AVX2) ;;
        avx512) caps=(avx512 AVX512_CORE AVX512) ;;
        avx512bf16) caps=(avx512 AVX512_CORE_BF16 AVX512) ;;
        amx) caps=(avx512 AVX512_CORE_AMX AVX512) ;;
        *) echo "VLA_CPU=$VLA_CPU: no PyTorch caps for it (scalar, avx2, avx512, avx512bf16, amx)" >&2; exit 2 ;;
    esac
    export VLA_CPU ATEN_CPU_CAPABILITY="${ATEN_CPU_CAPABILITY:-${caps[0]}}" \
        ONEDNN_MAX_CPU_ISA="${ONEDNN_MAX_CPU_ISA:-${caps[1]}}" \
        MKL_ENABLE_INSTRUCTIONS="${MKL_ENABLE_INSTRUCTIONS:-${caps[2]}}"
fi
echo "VLA_CPU=${VLA_CPU:-} ATEN_CPU_CAPABILITY=${ATEN_CPU_CAPABILITY:-} ONEDNN_MAX_CPU_ISA=${ONEDNN_MAX_CPU_ISA:-} MKL_ENABLE_INSTRUCTIONS=${MKL_ENABLE_INSTRUCTIONS:-}" >&2

cargo build --release -q -p vla-cli --manifest-path "$ROOT/Cargo.toml"
VLA="${CARGO_TARGET_DIR:-$ROOT/target}/release/vla"

# REUSE=1 keeps the JSON of runs already in $OUT_DIR (e.g. to redo one failed engine).
for p in f32 bf16; do
    [ "${REUSE:-0}" = 1 ] && [ -s "$OUT_DIR/vla_$p.json" ] && continue
    echo "vla bench --precision $p …" >&2
    "$VLA" bench --model "$FIXTURE/checkpoint" --inputs "$FIXTURE/reference.safetensors" \
        --precision "$p" --runs "$RUNS" --warmup "$WARMUP" --json > "$OUT_DIR/vla_$p.json"
done
for d in float32 bfloat16; do
    [ "${REUSE:-0}" = 1 ] && [ -s "$OUT_DIR/torch_$d.json" ] && continue
    echo "bench_pytorch.py --dtype $d …" >&2
    "$PY" "$ROOT/tools/reference/bench_pytorch.py" "$FIXTURE" --dtype "$d" --runs "$RUNS" --warmup "$WARMUP" \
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
print(f"\nfixture: {fixture} · threads: torch {t['float32']['torch_threads']}, vla {v['f32']['threads']}")
def kernels(r):
    # What `vla bench` names: few rows, many rows, the action expert's rows (older JSON lacks some).
    return " / ".join(r.get(k, "?") for k in ("kernel", "many_rows_kernel", "action_expert_kernel"))
print(f"vla kernels (few rows / many rows / action expert): f32 {kernels(v['f32'])}; bf16 {kernels(v['bf16'])}")
print(f"PyTorch: ATen capability {t['float32'].get('cpu_capability', '?')}, caps {t['float32'].get('cpu_caps', {})}\n")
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
    "vla_bf16_over_vla_f32": chunk_s(v["bf16"]) / chunk_s(v["f32"]),
}
print(json.dumps({"speedup": ratios, "kernel": {p: v[p]["kernel"] for p in v}}))
PY
echo "raw JSON: $OUT_DIR" >&2
