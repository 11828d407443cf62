#!/bin/bash
# Fly a quadstack campaign as a Slurm array of N shards and merge them when all succeeded.
#
#   deploy/slurm/submit.sh CAMPAIGN N OUTDIR [QUADSTACK] [-- SBATCH_OPTIONS...]
#
# QUADSTACK defaults to target/release/quadstack of this clone. The campaign is loaded first
# (`quadstack sweep --check`): one that does not load is refused naming the file and the field,
# and nothing is submitted. SBATCH_OPTIONS go to both jobs (a partition, an account,
# --cpus-per-task=C for the shards). Prints the two job ids; re-run it after a failure and
# only the missing shards fly (the others are skipped).
set -euo pipefail
here=$(cd "$(dirname "$0")" >/dev/null && pwd)
usage="usage: submit.sh CAMPAIGN N OUTDIR [QUADSTACK] [-- SBATCH_OPTIONS...]"
args=()
while [ $# -gt 0 ] && [ "$1" != "--" ]; do args+=("$1"); shift; done
[ "${1:-}" = "--" ] && shift
if [ ${#args[@]} -lt 3 ] || [ ${#args[@]} -gt 4 ]; then
    echo "$usage" >&2
    exit 2
fi
campaign=${args[0]} n=${args[1]} out=${args[2]}
bin=${args[3]:-$here/../../target/release/quadstack}
if ! [[ $n =~ ^[1-9][0-9]*$ ]]; then
    echo "submit.sh: N must be a whole number of shards, at least 1; got '$n'" >&2
    exit 2
fi
if [ ! -x "$bin" ]; then
    echo "submit.sh: $bin: no quadstack binary there (build it: cargo build --release)" >&2
    exit 2
fi
if [ ! -f "$campaign" ]; then
    echo "submit.sh: $campaign: no such campaign file" >&2
    exit 2
fi
bin=$(realpath "$bin")
campaign=$(realpath "$campaign")
"$bin" sweep --campaign "$campaign" --check
mkdir -p "$out"
out=$(realpath "$out")
array=$(sbatch --parsable --array="1-$n" --output="$out/slurm-%A_%a.out" "$@" \
    "$here/sweep.sbatch" "$campaign" "$n" "$out" "$bin")
array=${array%%;*}
echo "array $array submitted ($n shards)"
merge=$(sbatch --parsable --dependency="afterok:$array" --output="$out/slurm-merge-%j.out" "$@" \
    "$here/merge.sbatch" "$campaign" "$n" "$out" "$bin")
merge=${merge%%;*}
echo "array $array ($n shards), merge $merge; results in $out"
