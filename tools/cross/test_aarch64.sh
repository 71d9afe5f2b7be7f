#!/usr/bin/env bash
# The aarch64 (NEON) kernels, run here under user-mode emulation: the kernel crate's tests
# (every kernel against the f64 triple loop) and the command line's kernel-path tests (the
# tiny fixtures through `vla` at VLA_CPU=scalar and neon against lerobot's actions), built
# for aarch64-unknown-linux-gnu and run by qemu-aarch64. Emulation checks what the kernels
# compute, not how fast: no timing here means anything.
#
#     tools/cross/test_aarch64.sh [extra cargo test arguments]
#
# Installs what it needs (Debian: qemu-user, the aarch64 cross gcc and libc; rustup: the
# target) when it is missing; if that fails it prints one line starting
# `SKIPPED: aarch64 NEON tests: ` with the reason and exits with AARCH64_INSTALL_FAILURE_STATUS
# (default 1; CI sets 0, so that a registry outage does not fail the build, while a failing
# test still does, and .ci/run repeats the SKIPPED line as its last). CARGO_TARGET_DIR defaults to
# target/aarch64, beside the host build.
set -euo pipefail
cd "$(dirname "$0")/../.."

TARGET=aarch64-unknown-linux-gnu
SYSROOT=/usr/aarch64-linux-gnu
PACKAGES=(qemu-user gcc-aarch64-linux-gnu libc6-dev-arm64-cross)
apt_install() {
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${PACKAGES[@]}" >&2
}
# Sets REASON and fails when a tool cannot be had.
install() {
    if ! command -v qemu-aarch64 >/dev/null || ! command -v aarch64-linux-gnu-gcc >/dev/null \
        || [ ! -d "$SYSROOT/lib" ]; then
        command -v apt-get >/dev/null \
            || { REASON="no apt-get to install ${PACKAGES[*]} (install qemu-user and an aarch64 cross gcc + libc)"; return 1; }
        apt_install || { apt-get update -qq >&2 && apt_install; } \
            || { REASON="apt-get could not install ${PACKAGES[*]}"; return 1; }
    fi
    if ! rustup target list --installed | grep -qx "$TARGET"; then
        rustup target add "$TARGET" >&2 || { REASON="rustup could not add the $TARGET target"; return 1; }
    fi
}
REASON=
if ! install; then
    # Only the tools could not be had (no root, no apt, no rustup download): say so on a line
    # CI collects (.ci/run repeats it last) and leave the exit status to the caller's choice;
    # a failing test below always fails.
    echo "SKIPPED: aarch64 NEON tests: ${REASON:-the emulator or cross toolchain could not be installed}"
    exit "${AARCH64_INSTALL_FAILURE_STATUS:-1}"
fi

export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64 -L $SYSROOT"
# The command-line tests start `vla` themselves: through the same emulator.
export VLA_TEST_RUNNER="$CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target/aarch64}"

cargo test --release --locked --target "$TARGET" -p vla-kernels "$@"
cargo test --release --locked --target "$TARGET" -p vla-cli --test cpu_paths "$@"
