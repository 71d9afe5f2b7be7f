#!/usr/bin/env bash
# The long soak of vla-server: well-behaved and faulty clients against the fake policy, in one
# process on loopback, for a few minutes; prints requests, faults by kind, p50/p99 latency, RSS
# and threads, and exits 1 on a lost or crossed reply, a wrongly answered fault, RSS growth past
# the limit, a thread left behind, or a server that stopped serving. The short version runs in
# CI as crates/server/tests/soak.rs.
#
#   tools/soak/run.sh                       # 300 s, 4 + 4 clients
#   tools/soak/run.sh --duration-s 60 --clients 8 --faulty-clients 8
#
# Any flag of the soak example passes through (--help lists them). The log goes to
# target/soak/soak-<time>.log as well.
set -euo pipefail
cd "$(dirname "$0")/../.."
log_dir="${CARGO_TARGET_DIR:-target}/soak"
mkdir -p "$log_dir"
log="$log_dir/soak-$(date +%Y%m%d-%H%M%S).log"
nice -n 10 cargo build --release --locked -p vla-server --example soak
bin="${CARGO_TARGET_DIR:-target}/release/examples/soak"
echo "soak: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//'), $(nproc) cores; log $log" | tee "$log"
args=(--duration-s 300 "$@")
nice -n 10 "$bin" "${args[@]}" 2>&1 | tee -a "$log"
