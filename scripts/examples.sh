#!/usr/bin/env bash
# Run every command of README.md's examples block (between <!-- examples:begin --> and
# <!-- examples:end -->) exactly as written, with `roadsense` the release binary; CI runs this
# after the tests. With --full, also the recipes block (<!-- recipes:begin/end -->: remaking
# the shipped checkpoints, an hour or more on 2 cores). Stops at the first failing command.
set -euo pipefail
cd "$(dirname "$0")/.."
block=examples
[ "${1:-}" = "--full" ] && block="examples recipes"
cargo build --release --quiet
bin="${CARGO_TARGET_DIR:-$PWD/target}/release"
export PATH="$bin:$PATH"
for b in $block; do
  cmds=$(awk "/<!-- $b:begin -->/{on=1; next} /<!-- $b:end -->/{on=0} on && /^roadsense /" README.md)
  [ -n "$cmds" ] || { echo "README.md has no $b block" >&2; exit 1; }
  while IFS= read -r line; do
    echo "+ $line"
    start=$(date +%s)
    bash -c "set -euo pipefail; $line" </dev/null
    echo "  ok ($(( $(date +%s) - start )) s)"
  done <<< "$cmds"
done
echo "every README $block command ran"
