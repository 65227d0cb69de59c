#!/usr/bin/env bash
# The checks that need another CPU, above all one with AVX-512 (the host of a lent
# device machine, say): the planner's bit identity on every vector unit, and its speed
# on AVX-512 against AVX2 on the same machine. The device machine cannot reach
# crates.io, so nothing is built there: the binaries are built and stripped here, and
# carried.
#
#     bench/device.sh prepare   # here: builds, strips into target/device/ (about 20 MB)
#     bench/device.sh run       # there, with target/device carried; or here, to try it
#
# `run` prints the CPU and its vector extensions, runs the determinism tests (which
# compare the plans of every vector unit the CPU has, and of 1 and 2 threads, bit for
# bit, and print the units they compared), then `tmppi bench` at navigation K = 500 and
# racing K = 10000 on 1 and 2 threads, capped at AVX-512 and at AVX2 in turn.
set -euo pipefail
cd "$(dirname "$0")/.."
out=target/device

case "${1:-}" in
prepare)
    cargo build --release --locked --bin tmppi
    # The test binary's path, from cargo's own report of what it built.
    tests=$(cargo test --release --locked -p tmppi-envs --test determinism --no-run \
        --message-format=json 2>/dev/null | python3 -c '
import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable") \
            and m["target"]["name"] == "determinism":
        print(m["executable"])')
    [[ -n "$tests" ]] || { echo "error: cargo built no determinism test binary" >&2; exit 1; }
    mkdir -p "$out"
    strip -o "$out/tmppi.tmp" target/release/tmppi && mv "$out/tmppi.tmp" "$out/tmppi"
    strip -o "$out/determinism.tmp" "$tests" && mv "$out/determinism.tmp" "$out/determinism"
    git rev-parse --short HEAD > "$out/commit"
    du -sh "$out"
    ;;
run)
    for f in tmppi determinism commit; do
        [[ -e "$out/$f" ]] || { echo "error: $out/$f is missing: run \`bench/device.sh prepare\` first (and carry $out)" >&2; exit 1; }
    done
    echo "binaries of $(cat "$out/commit"); $(grep -m1 'model name' /proc/cpuinfo)"
    echo "vector extensions: $(grep -m1 -o -w -E 'avx512f|avx512bw|avx512cd|avx512dq|avx512vl|avx2|fma' /proc/cpuinfo | sort -u | tr '\n' ' ')"
    "$out/determinism" --nocapture --test-threads 1
    for unit in avx512 avx2; do
        "$out/tmppi" bench --task nav2d --samples 500 --threads 1,2 --vector-unit "$unit"
        "$out/tmppi" bench --task racing --samples 10000 --threads 1,2 --vector-unit "$unit"
    done
    ;;
*)
    echo "usage: bench/device.sh prepare|run" >&2
    exit 2
    ;;
esac
