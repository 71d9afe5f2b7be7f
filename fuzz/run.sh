#!/usr/bin/env bash
# Run every libFuzzer target (or the ones named) for SECONDS each, seeded from the committed
# fixtures, and print one line per target: runs, corpus, crashes. Needs `cargo install
# cargo-fuzz`; nightly features come from RUSTC_BOOTSTRAP=1 on the stable toolchain.
#
#   fuzz/run.sh 60                    # all targets, 60 s each
#   fuzz/run.sh 120 codec npy         # those two
#
# A crash leaves its input in fuzz/artifacts/<target>/ (add it to that crate's tests/fuzz.rs
# as a regression case). Logs: fuzz/target/logs/<target>.log.
set -euo pipefail
cd "$(dirname "$0")"
secs="${1:-60}"
shift || true
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    targets=(codec observation model_config checkpoint_safetensors checkpoint_config
             lerobot_processor openpi_norm_stats tokenizer_json sentencepiece image npy)
fi
export RUSTC_BOOTSTRAP=1
# cargo fuzz builds every dependency again (coverage instrumentation): its own target dir
tdir="${FUZZ_TARGET_DIR:-target}"
fx=../crates/preprocess/tests/fixtures
ck=../tests/fixtures/tiny_f32_1cam/checkpoint

seed() { # target files...
    local t="$1"; shift
    mkdir -p "corpus/$t"
    for f in "$@"; do cp "$f" "corpus/$t/"; done
}
mkdir -p corpus target/logs
seed codec ../crates/server/tests/fixtures/*.msgpack
seed observation ../crates/server/tests/fixtures/*.msgpack
seed model_config "$ck/config.json"
seed checkpoint_config "$ck/config.json"
seed checkpoint_safetensors "$ck/model.safetensors"
seed lerobot_processor "$fx/ckpt_lerobot_quantiles/policy_preprocessor.json"
cp "$fx/ckpt_lerobot_meanstd/policy_preprocessor.json" corpus/lerobot_processor/meanstd.json
seed openpi_norm_stats "$fx/ckpt_openpi/norm_stats.json"
seed tokenizer_json "$fx/tokenizer.json"
seed sentencepiece "$fx"/spm/*.model
seed image "$fx/img_10x7.png" "$fx/img_gray_41x29.png" "$fx/img_37x53.png"
# small seeds the fixtures lack: a one-tensor safetensors file, f32 and f64 .npy arrays
python3 - <<'PY'
import json, struct
h = json.dumps({"model.x": {"dtype": "F32", "shape": [2], "data_offsets": [0, 8]}}).encode()
open("corpus/checkpoint_safetensors/small.safetensors", "wb").write(
    struct.pack("<Q", len(h)) + h + struct.pack("<2f", 0.5, -1.0))
import os
os.makedirs("corpus/npy", exist_ok=True)
for name, descr, fmt, shape in [("f32", "<f4", "f", (3, 4)), ("f64", "<f8", "d", (2, 1, 3))]:
    head = "{'descr': '%s', 'fortran_order': False, 'shape': %s, }" % (descr, shape)
    head += " " * ((64 - (10 + len(head) + 1) % 64) % 64) + "\n"
    n = 1
    for d in shape:
        n *= d
    body = struct.pack("<%d%s" % (n, fmt), *[i / 7 for i in range(n)])
    open("corpus/npy/%s.npy" % name, "wb").write(
        b"\x93NUMPY\x01\x00" + struct.pack("<H", len(head)) + head.encode() + body)
PY

nice -n 10 cargo fuzz build --target-dir "$tdir" >target/logs/build.log 2>&1 ||
    { tail -n 30 target/logs/build.log; echo "fuzz/run.sh: build failed (target/logs/build.log)"; exit 2; }
printf '%-24s %10s %8s %8s %s\n' target runs exec/s corpus result
for t in "${targets[@]}"; do
    log="target/logs/$t.log"
    # malloc_limit_mb: a single allocation over 256 MiB is a finding, as in the seeded tests
    if nice -n 10 cargo fuzz run --target-dir "$tdir" "$t" "corpus/$t" -- -max_total_time="$secs" \
        -malloc_limit_mb=256 -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 >"$log" 2>&1; then
        result=ok
    else
        result="CRASH (see $log, fuzz/artifacts/$t/)"
    fi
    runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo '?')
    rate=$(grep -o 'stat::average_exec_per_sec: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo '?')
    corpus=$(ls "corpus/$t" | wc -l)
    printf '%-24s %10s %8s %8s %s\n' "$t" "$runs" "$rate" "$corpus" "$result"
done
# the scratch checkpoints the targets write their cases into (fuzz/src/lib.rs)
rm -rf /dev/shm/vla-fuzz-* "${TMPDIR:-/tmp}"/vla-fuzz-*
