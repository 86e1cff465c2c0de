#!/usr/bin/env bash
# Run a roadsense random search as a Slurm job array on a shared folder, then summarize.
#
#   scripts/slurm/search-array.sh configs/search/table5.json /shared/search/table5 [trials]
#
# Submits one array task per trial (`roadsense search --trial-index $SLURM_ARRAY_TASK_ID`,
# one CPU each; a finished trial is skipped, an interrupted one resumes from its checkpoint)
# and a summarize job that runs after all tasks end (`--dependency=afterany`).
# The roadsense binary (target/release/roadsense) and the dataset must be reachable from
# every node at the same paths.
set -euo pipefail
config="$1"; out="$2"
trials="${3:-$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['trials'])" "$config")}"
bin="${ROADSENSE_BIN:-$(pwd)/target/release/roadsense}"
mkdir -p "$out/slurm"
array=$(sbatch --parsable --array=0-$((trials - 1)) --cpus-per-task=1 \
    --job-name=roadsense-search --output="$out/slurm/trial-%a.out" \
    --export=ALL,RAYON_NUM_THREADS=1 \
    --wrap="$bin search --config $config --out $out --trial-index \$SLURM_ARRAY_TASK_ID")
summary=$(sbatch --parsable --dependency=afterany:$array --job-name=roadsense-summary \
    --output="$out/slurm/summary.out" --wrap="$bin search --summarize $out")
echo "submitted array $array ($trials trials) and summary $summary"
