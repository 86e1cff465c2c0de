#!/usr/bin/env bash
# Run PyTorch's and roadsense's LSTM benchmarks back to back on this machine, so every
# ratio in BENCHMARKS.md comes from one run: installs CPU PyTorch in a virtual environment
# if needed (ROADSENSE_BENCH_VENV, default ~/.cache/roadsense/bench-venv), then runs
# scripts/bench_pytorch.py and `roadsense bench --pytorch`.
#
#   scripts/bench.sh [extra roadsense bench arguments, e.g. --only lstm]
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${ROADSENSE_BENCH_VENV:-$HOME/.cache/roadsense/bench-venv}"
if ! "$venv/bin/python" -c "import torch" 2>/dev/null; then
    echo "bench.sh: installing PyTorch into $venv" >&2
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet torch numpy
fi
threads="$(nproc)"
out="$(mktemp -d)/pytorch.json"
"$venv/bin/python" scripts/bench_pytorch.py --out "$out" --threads "$threads"
cargo build --release --quiet
target/release/roadsense bench --pytorch "$out" "$@"
cp "$out" BENCHMARKS.pytorch.json
