#!/bin/bash
# One shard of a quadstack campaign per array task: task I of N flies the campaign's draws
# I-1 mod N and writes their mergeable state to OUTDIR/shard-I-of-N.json, whole or not at all
# (quadstack writes a temporary file and renames it). A shard already written is skipped, so
# a re-submitted array flies only what is missing. submit.sh submits this and the merge.
#
#   sbatch --array=1-N [--cpus-per-task=C] sweep.sbatch CAMPAIGN N OUTDIR QUADSTACK
#
# CAMPAIGN, OUTDIR and QUADSTACK (the binary) must be paths every node sees.
#SBATCH --job-name=quadstack-sweep
#SBATCH --cpus-per-task=1
set -euo pipefail
if [ $# -ne 4 ]; then
    echo "sweep.sbatch: expected CAMPAIGN N OUTDIR QUADSTACK, got $# arguments" >&2
    exit 2
fi
campaign=$1 n=$2 out=$3 bin=$4
i=${SLURM_ARRAY_TASK_ID:?sweep.sbatch: not an array task (submit with --array=1-N)}
shard="$out/shard-$i-of-$n.json"
if [ -s "$shard" ]; then
    echo "shard $i/$n: already done ($shard), skipped"
    exit 0
fi
# As many threads as Slurm gave this task cores (rayon would otherwise take the node's).
export RAYON_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
echo "shard $i/$n on $(hostname) with $RAYON_NUM_THREADS thread(s)"
exec "$bin" sweep --campaign "$campaign" --shard "$i/$n" --shard-out "$shard"
