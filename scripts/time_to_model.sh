#!/usr/bin/env bash
# Time to model: the wall time to make a shipped checkpoint from its configs on this machine
# — the dataset generated from its data config, then `roadsense train` (the read-out's fit,
# when the model has one, and every epoch) — into a scratch folder, so nothing shipped is
# touched. Prints one Markdown table row for BENCHMARKS.md ("Time to model"): the dataset, the
# setup (loading, memory front-end, fits), the epochs, the total, and the time to the best
# epoch (the total less the epochs after the best one).
#
#   scripts/time_to_model.sh DATA_CONFIG TRAIN_CONFIG [KEEP_DIR]
#   e.g. scripts/time_to_model.sh configs/data/paper-1280.json configs/train/paper.json
# With KEEP_DIR the checkpoint it made is moved there (which must not exist) instead of
# being deleted with the scratch folder, e.g. to evaluate it.
set -euo pipefail
cd "$(dirname "$0")/.."
data="$1"
train="$2"
keep="${3:-}"
if [ -n "$keep" ] && [ -e "$keep" ]; then
  echo "time_to_model: $keep exists; give a new folder to keep the checkpoint in" >&2
  exit 2
fi
cargo build --release --quiet
bin="${CARGO_TARGET_DIR:-target}/release/roadsense"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
t0=$(date +%s.%N)
"$bin" dataset --config "$data" --out "$tmp/data" >/dev/null
t1=$(date +%s.%N)
# The train config with its dataset and checkpoint in the scratch folder (paths in a train
# config are relative to the config's folder; absolute ones are kept as they are).
python3 - "$train" "$tmp" <<'PY'
import json, sys
cfg = json.load(open(sys.argv[1]))
cfg["dataset"] = sys.argv[2] + "/data"
cfg["checkpoint"] = sys.argv[2] + "/ck"
json.dump(cfg, open(sys.argv[2] + "/train.json", "w"))
PY
"$bin" train --config "$tmp/train.json" >"$tmp/train.log" 2>&1
t2=$(date +%s.%N)
best=$(python3 -c "import json; s=json.load(open('$tmp/ck/state.json')); print(s['best_epoch'])")
epochs=$(($(wc -l <"$tmp/ck/log.csv") - 1))
# Seconds of the epochs (log.csv) and of everything else in training (the read-out's fit,
# loading, the memory front-end).
epoch_s=$(python3 -c "import csv; print(sum(float(r['seconds']) for r in csv.DictReader(open('$tmp/ck/log.csv'))))")
# ... and of the epochs up to the best one: the model exists once that epoch has been saved;
# the epochs after it are early stopping's patience, which only confirms it.
best_s=$(python3 -c "import csv; print(sum(float(r['seconds']) for r in csv.DictReader(open('$tmp/ck/log.csv')) if int(r['epoch']) <= $best))")
python3 - "$data" "$train" "$t0" "$t1" "$t2" "$epoch_s" "$best" "$epochs" "$best_s" <<'PY'
import sys
data, train, t0, t1, t2, ep, best, epochs, best_s = sys.argv[1:]
t0, t1, t2, ep, best_s = map(float, (t0, t1, t2, ep, best_s))
total = t2 - t0
to_best = total - ep + best_s
print(f"| `{train}` (data `{data}`) | {(t1 - t0) / 60:.1f} min | {(t2 - t1 - ep) / 60:.1f} min | "
      f"{ep / 60:.1f} min ({epochs} epochs, best {best}) | **{total / 60:.1f} min** | "
      f"{to_best / 60:.1f} min |")
PY
if [ -n "$keep" ]; then
  mkdir -p "$(dirname "$keep")"
  mv "$tmp/ck" "$keep"
fi
