#!/usr/bin/env bash
# Run PyTorch's and roadsense's LSTM benchmarks back to back on this machine, so every
# ratio in BENCHMARKS.md comes from one run: installs CPU PyTorch in a virtual environment
# if needed (ROADSENSE_BENCH_VENV, default ~/.cache/roadsense/bench-venv), then runs
# scripts/bench_pytorch.py and `roadsense bench --pytorch` in alternating rounds
# (ROADSENSE_BENCH_ROUNDS, default 3), the last one into ROADSENSE_BENCH_OUT (default
# BENCHMARKS.md), then scripts/bench_rounds.py's table of per-round ratios.
#
#   scripts/bench.sh [extra roadsense bench arguments of the last round, e.g. --only lstm]
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${ROADSENSE_BENCH_VENV:-$HOME/.cache/roadsense/bench-venv}"
if ! "$venv/bin/python" -c "import torch" 2>/dev/null; then
    echo "bench.sh: installing PyTorch into $venv" >&2
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet torch numpy
fi
threads="$(nproc)"
rounds="${ROADSENSE_BENCH_ROUNDS:-3}"
out="${ROADSENSE_BENCH_OUT:-BENCHMARKS.md}"
tmp="$(mktemp -d)"
cargo build --release --quiet
# Alternate the two sides, so a shared machine's drifts hit both alike: rounds 1..n-1 the
# LSTM figures only, the last round everything (into $out); then the per-round ratios.
files=()
for ((i = 1; i <= rounds; i++)); do
    "$venv/bin/python" scripts/bench_pytorch.py --out "$tmp/pytorch-$i.json" --threads "$threads"
    if ((i < rounds)); then
        "${CARGO_TARGET_DIR:-target}/release/roadsense" bench --only lstm --pytorch "$tmp/pytorch-$i.json" --out "$tmp/round-$i.md"
        files+=("$tmp/pytorch-$i.json" "$tmp/round-$i.json")
    else
        "${CARGO_TARGET_DIR:-target}/release/roadsense" bench --pytorch "$tmp/pytorch-$i.json" --out "$out" "$@"
        files+=("$tmp/pytorch-$i.json" "${out%.md}.json")
        cp "$tmp/pytorch-$i.json" BENCHMARKS.pytorch.json
    fi
done
python3 scripts/bench_rounds.py "$out" "${files[@]}"
