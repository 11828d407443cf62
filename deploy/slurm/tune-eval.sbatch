#!/bin/bash
# One shard of a `quadstack tune --shards N --runner slurm` evaluation: `tune` submits one
# array of N per gain set it evaluates (sbatch --wait) and reads the N answers back.
#
#   sbatch --wait --array=1-N tune-eval.sbatch REQUEST N DIR QUADSTACK
#
# REQUEST, DIR and QUADSTACK must be paths every node sees (tune's --workdir).
#SBATCH --job-name=quadstack-tune-eval
#SBATCH --cpus-per-task=1
set -euo pipefail
if [ $# -ne 4 ]; then
    echo "tune-eval.sbatch: expected REQUEST N DIR QUADSTACK, got $# arguments" >&2
    exit 2
fi
request=$1 n=$2 dir=$3 bin=$4
i=${SLURM_ARRAY_TASK_ID:?tune-eval.sbatch: not an array task (submit with --array=1-N)}
export RAYON_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
exec "$bin" tune-eval --request "$request" --shard "$i/$n" --out "$dir/answer-$i-of-$n.json"
