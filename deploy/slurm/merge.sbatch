#!/bin/bash
# Merge a campaign's shards (submit.sh runs it once every array task succeeded): the table a
# single run prints, OUTDIR/sweep.json (with each shard's host and wall time) and
# OUTDIR/results/ (figures, worst draws). `quadstack sweep merge` refuses shards of another
# campaign, seed or binary, and a missing or repeated shard, naming the file.
#
#   sbatch --dependency=afterok:ARRAY_JOB merge.sbatch CAMPAIGN N OUTDIR QUADSTACK
#SBATCH --job-name=quadstack-merge
#SBATCH --cpus-per-task=1
set -euo pipefail
if [ $# -ne 4 ]; then
    echo "merge.sbatch: expected CAMPAIGN N OUTDIR QUADSTACK, got $# arguments" >&2
    exit 2
fi
campaign=$1 n=$2 out=$3 bin=$4
shards=()
for i in $(seq 1 "$n"); do
    f="$out/shard-$i-of-$n.json"
    if [ -e "$f" ]; then shards+=("$f"); fi
done
if [ ${#shards[@]} -eq 0 ]; then
    echo "merge.sbatch: no shard of $n in $out" >&2
    exit 1
fi
"$bin" sweep merge --campaign "$campaign" --json "$out/sweep.json" --out "$out/results" "${shards[@]}"
