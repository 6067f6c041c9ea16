#!/bin/bash
# Adds up the partial results of every shard (render-shards.sbatch) into the outputs of the
# whole render, bit-identical to one process:  undique merge PARTS -o OUT
# Submitted by tools/slurm/submit.sh with --dependency=afterok:<array job>; by hand:
#   PARTS=$PWD/run/parts OUT=$PWD/run sbatch --dependency=afterok:JOBID \
#     --export=ALL,PARTS,OUT tools/slurm/merge.sbatch
# Environment:
#   PARTS    (required) the directory holding partial-K-of-N.undqpart of every shard
#   OUT      (required) output directory (cube.npy, image.png, waveform.csv, cube.json, summary.json)
#   UNDIQUE  the undique binary (default: `undique` on PATH)
#SBATCH --job-name=undique-merge
#SBATCH --cpus-per-task=1
set -euo pipefail

fail() { echo "merge.sbatch: $*" >&2; exit 2; }

UNDIQUE=${UNDIQUE:-undique}
[ -n "${PARTS:-}" ] || fail "PARTS is not set (the directory of the partial results; pass it with sbatch --export=ALL,PARTS=DIR,...)"
[ -n "${OUT:-}" ] || fail "OUT is not set (the output directory; pass it with sbatch --export=ALL,OUT=DIR,...)"
[ -d "$PARTS" ] || fail "parts directory $PARTS not found on $(hostname)"
command -v "$UNDIQUE" >/dev/null || fail "undique binary \`$UNDIQUE\` not found on $(hostname) (set UNDIQUE=/path/to/undique)"

echo "merge: $PARTS -> $OUT on $(hostname)"
exec "$UNDIQUE" merge "$PARTS" -o "$OUT"
