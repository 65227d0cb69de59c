#!/usr/bin/env bash
# The one command of the peer benchmark: tmppi and its peers (pytorch_mppi, numpy, JAX) on
# the same two planning problems, in one run, on this machine.
#
#   bench/peers/run.sh [DIR] [peers.py options, e.g. --quick]
#
# DIR (default runs/bench-peers) receives tmppi's export (DIR/export, a folder of its
# own: `tmppi bench --export` writes only into a folder it made), tmppi's timings
# before the peers (ours.json), the peers' numbers and tmppi's timed beside each K's
# peers, which the table uses (peers.json), and the printed report (report.md).
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$repo"
dir="runs/bench-peers"
if [[ $# -gt 0 && "$1" != -* ]]; then
    dir="$1"
    shift
fi
mkdir -p "$dir"

bash bench/peers/setup.sh
cargo build --release --bin tmppi

{
    echo "# tmppi vs pytorch_mppi, numpy MPPI and JAX MPPI"
    echo
    echo "commit $(git describe --always --dirty), $(date -u +%Y-%m-%dT%H:%M:%SZ)"
    echo "command: bench/peers/run.sh $dir $*"
    echo
    target/release/tmppi bench --json --export "$dir/export" > "$dir/ours.json"
    bench/peers/.venv/bin/python bench/peers/peers.py --export "$dir/export" --ours "$dir/ours.json" \
        --tmppi target/release/tmppi --json-out "$dir/peers.json" "$@"
} | tee "$dir/report.md"
